//! The engine speed of a cycle from its encoder edge times: the mean over the window, and the
//! lowest and highest instantaneous speed from edge to edge.

use super::simd::avx2_dispatch;

/// The mean, lowest and highest speed (rpm) of a window of `n` slots `step_deg` apart whose
/// edge times are `times` (the window's slots and its closure, as far as the stream holds
/// them); `(t_start, t_last, t_close)` are the times of the first, the last and the closing
/// slot. NaN where the times do not increase.
pub(super) fn of_window(
    times: &[i64],
    (t_start, t_last, t_close): (i64, i64, Option<i64>),
    n: usize,
    step_deg: f64,
) -> (f64, f64, f64) {
    let span = match t_close {
        Some(t) => (t - t_start, n),
        None => (t_last - t_start, n - 1),
    };
    let rpm = if span.0 > 0 {
        span.1 as f64 * step_deg / 360.0 / (span.0 as f64 * 1e-9) * 60.0
    } else {
        f64::NAN
    };
    // Instantaneous speed from edge to edge: the shortest interval is the fastest.
    let (dt_min, dt_max) = interval_range(times);
    let rpm_of = |dt: i64| step_deg / 360.0 / (dt as f64 * 1e-9) * 60.0;
    if dt_max > 0 {
        (rpm, rpm_of(dt_max), rpm_of(dt_min))
    } else {
        (rpm, f64::NAN, f64::NAN)
    }
}

avx2_dispatch! {
    /// The shortest positive and the longest interval between consecutive `times` (`i64::MAX`
    /// and 0 where there are none). Baseline x86-64 has no 64-bit integer comparison in its
    /// vector unit; AVX2 has.
    fn interval_range = interval_range_lanes(times: &[i64]) -> (i64, i64)
}

/// [`interval_range`] in four lanes, so that the comparisons do not wait for each other.
#[inline(always)]
fn interval_range_lanes(times: &[i64]) -> (i64, i64) {
    let (mut lo, mut hi) = ([i64::MAX; 4], [0i64; 4]);
    let Some((_, to)) = times.split_first() else {
        return (i64::MAX, 0);
    };
    let from = &times[..to.len()];
    let mut take = |lane: usize, dt: i64| {
        // The longest starts at 0, so a non-positive interval never raises it.
        lo[lane] = lo[lane].min(if dt > 0 { dt } else { i64::MAX });
        hi[lane] = hi[lane].max(dt);
    };
    let (a, b) = (from.chunks_exact(4), to.chunks_exact(4));
    let (rest_a, rest_b) = (a.remainder(), b.remainder());
    for (a, b) in a.zip(b) {
        for lane in 0..4 {
            take(lane, b[lane] - a[lane]);
        }
    }
    for (lane, (a, b)) in rest_a.iter().zip(rest_b).enumerate() {
        take(lane, b - a);
    }
    (
        lo.into_iter().min().unwrap_or(i64::MAX),
        hi.into_iter().max().unwrap_or(0),
    )
}

#[cfg(test)]
mod tests {
    use super::interval_range;

    /// The intervals as the edge loop took them before the kernel: one by one.
    fn one_by_one(times: &[i64]) -> (i64, i64) {
        let (mut lo, mut hi) = (i64::MAX, 0);
        for w in times.windows(2) {
            let dt = w[1] - w[0];
            if dt > 0 {
                lo = lo.min(dt);
                hi = hi.max(dt);
            }
        }
        (lo, hi)
    }

    #[test]
    fn the_interval_kernel_equals_the_edge_by_edge_extremes() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in 0..40 {
            for _ in 0..200 {
                let mut t = 0i64;
                let times: Vec<i64> = (0..len)
                    .map(|_| {
                        // Mostly rising, with stalls and steps back.
                        t += (next() % 2000) as i64 - 200;
                        t
                    })
                    .collect();
                assert_eq!(interval_range(&times), one_by_one(&times), "{times:?}");
            }
        }
    }
}
