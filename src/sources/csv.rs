//! CSV trace reader (placeholder; filled in by the CSV work).
