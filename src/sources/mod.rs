//! Sources: where raw records come from.

pub mod can;
pub mod candump;
pub mod csv;
pub mod shm;
pub mod traces;
