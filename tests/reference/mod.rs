//! The motored reference and its case grid, shared by the tests that use them.
//!
//! This is the **tuning set**: the TDC model fit's search window, its crevice fallback and
//! its systematic uncertainty term were fitted on it, so what it shows is in-family accuracy.
//! A figure that claims to hold on engines outside that family needs a reference the method
//! was never tuned on.
#![allow(dead_code)]

pub mod cases;
pub mod fired;
pub mod motored;
