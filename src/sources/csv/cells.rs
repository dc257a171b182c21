//! One cell of a delimited file as a number: plain decimals by an exact fast path, eight
//! bytes at a time where it can, anything else by `str::parse::<f64>` on the cell's slice.

/// Powers of ten that are exact in f64.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Parses a plain decimal (`[+-]?digits[.digits]`, at least one digit, leading and trailing
/// spaces allowed) starting at `start`, ending at a separator `sep`, a line end or the end of
/// input. Returns the value and the index of the terminating byte (`sep`, `\n` or `bytes.len()`;
/// a `\r` before `\n` is skipped). With `comma_decimal` a comma is also a decimal point.
///
/// This is Clinger's fast path: when the digits form an integer `m <= 2^53` and there are at most
/// 22 fraction digits, both `m` and `10^k` are exact in f64 and one IEEE division gives the
/// correctly rounded result, identical to `str::parse`. Anything else (exponents, more digits,
/// `nan`, stray characters) returns `None` and the caller falls back to `str::parse`.
#[inline(always)]
pub(super) fn fast_decimal(
    bytes: &[u8],
    start: usize,
    sep: u8,
    comma_decimal: bool,
) -> Option<(f64, usize)> {
    let mut i = start;
    let at = |i: usize| bytes.get(i).copied();
    while at(i) == Some(b' ') {
        i += 1;
    }
    let negative = match at(i) {
        Some(b'-') => {
            i += 1;
            true
        }
        Some(b'+') => {
            i += 1;
            false
        }
        _ => false,
    };
    let (mantissa, digits, fraction, after) = match eight_at_a_time(bytes, i, comma_decimal) {
        Some(parts) => parts,
        None => digit_by_digit(bytes, i, comma_decimal)?,
    };
    i = after;
    if digits == 0 || mantissa > (1u64 << 53) || fraction >= POW10.len() {
        return None;
    }
    while at(i) == Some(b' ') {
        i += 1;
    }
    match at(i) {
        None => {}
        Some(b) if b == sep || b == b'\n' => {}
        Some(b'\r') if matches!(at(i + 1), None | Some(b'\n')) => i += 1,
        Some(_) => return None,
    }
    let magnitude = mantissa as f64 / POW10[fraction];
    Some((if negative { -magnitude } else { magnitude }, i))
}

/// The digits of a decimal from `i`: its mantissa, the count of its digits and of those
/// after the point, and where it ends; None past 19 digits.
fn digit_by_digit(
    bytes: &[u8],
    mut i: usize,
    comma_decimal: bool,
) -> Option<(u64, u32, usize, usize)> {
    let at = |i: usize| bytes.get(i).copied();
    let mut mantissa: u64 = 0;
    let mut digits = 0u32;
    let mut fraction = 0usize;
    while let Some(b @ b'0'..=b'9') = at(i) {
        if digits == 19 {
            return None;
        }
        mantissa = mantissa * 10 + u64::from(b - b'0');
        digits += 1;
        i += 1;
    }
    if at(i) == Some(b'.') || (comma_decimal && at(i) == Some(b',')) {
        i += 1;
        while let Some(b @ b'0'..=b'9') = at(i) {
            if digits == 19 {
                return None;
            }
            mantissa = mantissa * 10 + u64::from(b - b'0');
            digits += 1;
            fraction += 1;
            i += 1;
        }
    }
    Some((mantissa, digits, fraction, i))
}

/// What [`digit_by_digit`] gives, eight bytes at a time, for the usual cell of at most seven
/// digits before the point and seven after it (the printed values of DAQ exports); None for
/// anything longer, or too near the end of the bytes to load eight.
#[inline(always)]
fn eight_at_a_time(
    bytes: &[u8],
    i: usize,
    comma_decimal: bool,
) -> Option<(u64, u32, usize, usize)> {
    let load = |at: usize| -> Option<u64> {
        let chunk = bytes.get(at..at + 8)?;
        Some(u64::from_le_bytes(chunk.try_into().ok()?))
    };
    let whole = load(i)?;
    let n_whole = leading_digits(whole);
    if n_whole == 8 {
        return None;
    }
    let point = bytes[i + n_whole];
    if !(point == b'.' || (comma_decimal && point == b',')) {
        return Some((digits_value(whole, n_whole), n_whole as u32, 0, i + n_whole));
    }
    let part = load(i + n_whole + 1)?;
    let n_part = leading_digits(part);
    if n_part == 8 {
        return None;
    }
    let mantissa = digits_value(whole, n_whole) * POW10_INT[n_part] + digits_value(part, n_part);
    let end = i + n_whole + 1 + n_part;
    Some((mantissa, (n_whole + n_part) as u32, n_part, end))
}

/// 10^k for the digits after the point that [`eight_at_a_time`] reads.
const POW10_INT: [u64; 8] = [1, 10, 100, 1000, 10_000, 100_000, 1_000_000, 10_000_000];

/// How many of the eight bytes of `w` (first byte lowest) are ASCII digits before the first
/// that is not.
#[inline(always)]
fn leading_digits(w: u64) -> usize {
    const LOW: u64 = 0x0F0F_0F0F_0F0F_0F0F;
    let x = w ^ 0x3030_3030_3030_3030;
    // A byte is a digit when its high nibble is now 0 and its low nibble at most 9 (adding 6
    // carries into bit 4 from 10 on); no sum carries into the next byte.
    let other = (x & !LOW) | (((x & LOW) + 0x0606_0606_0606_0606) & 0x1010_1010_1010_1010);
    let flags =
        (((other & 0x7F7F_7F7F_7F7F_7F7F) + 0x7F7F_7F7F_7F7F_7F7F) | other) & 0x8080_8080_8080_8080;
    (flags.trailing_zeros() / 8) as usize
}

/// The value of the first `n` (< 8) bytes of `w`, all digits, as a decimal number.
#[inline(always)]
fn digits_value(w: u64, n: usize) -> u64 {
    if n == 0 {
        return 0;
    }
    // The digits to the top bytes, zeros (leading digits) below them; then pairs, fours and
    // eights of digits combined by multiplication.
    let v = (w & 0x0F0F_0F0F_0F0F_0F0F) << (8 * (8 - n));
    let v = (v.wrapping_mul(10 * 256 + 1) >> 8) & 0x00FF_00FF_00FF_00FF;
    let v = (v.wrapping_mul(100 * 65536 + 1) >> 16) & 0x0000_FFFF_0000_FFFF;
    v.wrapping_mul(10000 * (1 << 32) + 1) >> 32
}

/// What one cell holds.
pub(in crate::sources) enum Cell {
    Number(f64),
    Empty,
    /// Not a number; the byte range of the trimmed cell text.
    Bad(usize, usize),
}

/// Parses the cell starting at `start`; returns it and the index of its terminating byte.
pub(in crate::sources) fn scan_cell(
    bytes: &[u8],
    start: usize,
    sep: u8,
    comma_decimal: bool,
) -> (Cell, usize) {
    if let Some((value, end)) = fast_decimal(bytes, start, sep, comma_decimal) {
        return (Cell::Number(value), end);
    }
    let len = bytes[start..]
        .iter()
        .position(|&b| b == sep || b == b'\n')
        .unwrap_or(bytes.len() - start);
    let end = start + len;
    let raw = &bytes[start..end];
    let text = raw.trim_ascii();
    if text.is_empty() {
        return (Cell::Empty, end);
    }
    let text_start = start + (raw.len() - raw.trim_ascii_start().len());
    let bad = Cell::Bad(text_start, text_start + text.len());
    let mut buffer = [0u8; 64];
    let text = if comma_decimal && text.contains(&b',') && text.len() <= buffer.len() {
        let buffer = &mut buffer[..text.len()];
        for (out, &b) in buffer.iter_mut().zip(text) {
            *out = if b == b',' { b'.' } else { b };
        }
        &*buffer
    } else {
        text
    };
    match std::str::from_utf8(text).ok().and_then(|s| s.parse().ok()) {
        Some(value) => (Cell::Number(value), end),
        None => (bad, end),
    }
}
