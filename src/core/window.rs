//! Cutting a cylinder's window out of the slot stream, with the filter's look-ahead on both
//! sides, and screening its samples.

use crate::result::Flag;

use super::angle::SLOT_DROPOUT;
use super::simd::avx2_dispatch;
use super::Core;

/// One cylinder's window, gathered for evaluation.
pub(super) enum Gather {
    /// The cylinder has no pressure channel.
    Missing,
    /// The window cannot be evaluated (non-finite samples, dropout); the flags say why.
    Bad(Vec<Flag>),
    /// The window is ready; the flags so far. It lies in the slot stream from the given
    /// buffer position (margins included) where the stream holds it whole, else in
    /// `Core::bufs`.
    Ready(Vec<Flag>, Option<usize>),
}

avx2_dispatch! {
    /// Whether every sample of `window` is finite, and whether every one lies within `[lo, hi]`,
    /// in one pass.
    pub(super) fn screen = screen_lanes(window: &[f64], range: [f64; 2]) -> (bool, bool)
}

#[inline(always)]
fn screen_lanes(window: &[f64], [lo, hi]: [f64; 2]) -> (bool, bool) {
    let (mut finite, mut inside) = (true, true);
    for chunk in window.chunks(64) {
        for &x in chunk {
            finite &= x.is_finite();
            inside &= !(x < lo || x > hi);
        }
        if !finite {
            break;
        }
    }
    (finite, inside)
}

impl Core {
    /// Gathers cylinder `k`'s window of the cycle at slot `s0`, with the filter's margins on
    /// both sides: in place where the stream holds it whole, else into `self.bufs[k]` with an
    /// odd reflection where the stream ends.
    pub(super) fn gather(&mut self, k: usize, s0: i64) -> Gather {
        let n = self.n;
        let Some(ch) = self.cylinders[k].channel else {
            return Gather::Missing;
        };
        let start = s0 + self.cylinders[k].phase_slots;
        let margin = self.filter.as_ref().map_or(0, |f| f.margin);
        let st = &self.angle.stream;
        let values = &st.values[ch];
        let buf = &mut self.bufs[k];
        buf.clear();
        let avail_lo = st.first;
        let avail_hi = st.first + values.len() as i64; // exclusive
        let lo = start - margin as i64;
        let total = n + 1 + 2 * margin;
        if avail_hi <= avail_lo {
            return Gather::Bad(vec![Flag::SensorDropout]);
        }
        let mut at = None;
        if lo >= avail_lo && lo + total as i64 <= avail_hi {
            // The usual case: the filter reads the stream itself, no copy.
            at = Some((lo - avail_lo) as usize);
        } else {
            let get = |s: i64| values[(s - avail_lo) as usize];
            let last = avail_hi - 1;
            for s in lo..lo + total as i64 {
                let v = if s < avail_lo {
                    2.0 * get(avail_lo) - get((2 * avail_lo - s).min(last))
                } else if s > last {
                    2.0 * get(last) - get((2 * last - s).max(avail_lo))
                } else {
                    get(s)
                };
                buf.push(v);
            }
            if start + n as i64 > last {
                // The stream ended one sample short: close the cycle periodically.
                buf[margin + n] = buf[margin];
            }
        }
        let window = match at {
            Some(p) => &values[p + margin..p + margin + n + 1],
            None => &buf[margin..margin + n + 1],
        };
        let mut flags = Vec::new();
        if st.faults_in(start, start + n as i64) & SLOT_DROPOUT != 0 {
            flags.push(Flag::SensorDropout);
        }
        let range = self.spec.channels[ch].range;
        let (finite, inside) = screen(window, range.unwrap_or([f64::NEG_INFINITY, f64::INFINITY]));
        if !finite {
            if !flags.contains(&Flag::SensorDropout) {
                flags.push(Flag::NonFinite);
            }
            return Gather::Bad(flags);
        }
        if range.is_some() && !inside {
            flags.push(Flag::OutOfRange);
        }
        Gather::Ready(flags, at)
    }
}
