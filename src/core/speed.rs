//! The engine speed of a cycle from its encoder edge times: the mean over the window, and the
//! lowest and highest instantaneous speed from edge to edge.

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
    // Instantaneous speed from edge to edge: the shortest interval is the fastest. Four
    // lanes, so that the comparisons do not wait for each other.
    let (mut lo, mut hi) = ([i64::MAX; 4], [0i64; 4]);
    let dts = times.windows(2).map(|w| w[1] - w[0]);
    for (i, dt) in dts.enumerate() {
        let lane = i % 4;
        if dt > 0 {
            lo[lane] = lo[lane].min(dt);
            hi[lane] = hi[lane].max(dt);
        }
    }
    let (dt_min, dt_max) = (
        lo.into_iter().min().unwrap_or(i64::MAX),
        hi.into_iter().max().unwrap_or(0),
    );
    let rpm_of = |dt: i64| step_deg / 360.0 / (dt as f64 * 1e-9) * 60.0;
    if dt_max > 0 {
        (rpm, rpm_of(dt_max), rpm_of(dt_min))
    } else {
        (rpm, f64::NAN, f64::NAN)
    }
}
