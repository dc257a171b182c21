//! TDC determination (placeholder; filled in by the TDC work).
