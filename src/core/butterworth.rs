//! Butterworth design and zero-phase filtering (placeholder; filled in by the filter work).
