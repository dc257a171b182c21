//! The independent motored reference and its case grid, shared by the tests that use them.
#![allow(dead_code)]

pub mod cases;
pub mod motored;
