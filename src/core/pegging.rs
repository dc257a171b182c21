//! Pegging (placeholder; filled in by the pegging work).
