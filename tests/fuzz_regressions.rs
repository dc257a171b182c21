//! Inputs the fuzz targets (`tests/fuzz/`) once crashed on, kept in `tests/fuzz/regressions/`
//! and run through the same code as their target, so a fix stays fixed.

use std::path::Path;

use frictiond::recording::reader::{ReadError, Reader};

fn regression(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz/regressions")
        .join(name)
}

/// A recording whose first chunk holds a record with a huge length field: the `mcap` crate's
/// chunk reader reserved that much memory and aborted; now the chunk is reported corrupt (its
/// data no longer matches its CRC, which is checked before any record is read; the bounded
/// record walk is tested in `recording::reader`) and the rest of the file is still read.
#[test]
fn mcap_chunk_with_a_huge_record_length_is_a_corrupt_chunk() {
    let (items, errors) = Reader::read_all([regression("mcap_replay-huge-record-length.mcap")]);
    assert!(
        matches!(&errors[0], ReadError::CorruptChunk { offset: 40, .. }),
        "{errors:?}"
    );
    eprintln!("{} items read, errors: {errors:?}", items.len());
}

/// A recording with a metadata record whose string length field says almost 4 GiB: the
/// `mcap` crate allocated that much before reading; now the record is reported malformed.
#[test]
fn mcap_record_with_a_huge_string_length_is_malformed() {
    let (_, errors) = Reader::read_all([regression("mcap_replay-huge-string-length.mcap")]);
    assert!(
        errors
            .iter()
            .any(|e| matches!(e, ReadError::Malformed { reason, .. } if reason.contains("needs"))),
        "{errors:?}"
    );
}

/// A record length of almost 2^64: the `mcap` crate added the 9 bytes of opcode and length
/// to it, wrapped around and panicked on a slice; now the record is too large and reported.
#[test]
fn mcap_record_length_that_overflows_is_reported_not_a_panic() {
    let (_, errors) = Reader::read_all([regression("mcap_replay-length-overflow.mcap")]);
    assert!(!errors.is_empty(), "no error for a corrupt record length");
    eprintln!("{errors:?}");
}
