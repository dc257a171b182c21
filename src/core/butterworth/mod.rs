//! Butterworth design and zero-phase filtering of crank-angle-resolved signals.
//!
//! [`butter`] designs a digital Butterworth low-pass or high-pass filter the way
//! `scipy.signal.butter(order, wn, btype, output='sos')` does: an analog prototype with its poles
//! on the unit circle, pre-warping of the cutoff, the bilinear transform, and grouping into
//! second-order sections. The sections differ from scipy's only in how the gain is spread: here
//! every section has unity gain at DC (low-pass) or at Nyquist (high-pass), so the internal
//! states stay on the scale of the signal. The cascaded transfer function is the same.
//!
//! [`Sos`] then offers causal filtering ([`Sos::sosfilt`]), scipy-compatible zero-phase
//! filtering of a whole record ([`Sos::sosfiltfilt`]), and the allocation-free windowed
//! zero-phase routines that the streaming core calls once per cylinder and engine cycle
//! ([`Sos::filtfilt_window`] and [`Sos::filtfilt_window_multi`]).
//!
//! All sections use the transposed direct form II, as scipy does. Within a section the sum
//! `b1 * x + z1 - a1 * y` is formed as `(b1 * x + z1) - a1 * y` rather than scipy's
//! `(b1 * x - a1 * y) + z1`, which shortens the loop-carried dependency chain by one addition;
//! the results differ from scipy's only by rounding.

use thiserror::Error;

/// Highest supported filter order. It keeps the cascade at no more than four sections.
pub const MAX_ORDER: u32 = 8;

/// Highest number of second-order sections a [`Sos`] can hold.
const MAX_SECTIONS: usize = 4;

/// Whether the filter passes the low or the high frequencies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BandType {
    /// Passes frequencies below the cutoff; unity gain at DC.
    LowPass,
    /// Passes frequencies above the cutoff; unity gain at Nyquist.
    HighPass,
}

/// Why a filter cannot be designed. Every variant carries the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DesignError {
    /// The order is outside `1..=8`.
    #[error("filter order {order} is outside 1..={MAX_ORDER}")]
    Order { order: u32 },
    /// The normalised cutoff is not finite or not strictly between 0 and 1.
    #[error(
        "normalised cutoff {wn} must be finite and strictly between 0 and 1 (fraction of Nyquist)"
    )]
    Wn { wn: f64 },
    /// The shaft speed is not finite and positive.
    #[error("shaft speed {speed_rpm} rpm must be finite and positive")]
    Speed { speed_rpm: f64 },
    /// There are no samples per revolution.
    #[error("samples per revolution must be positive, got {samples_per_rev}")]
    SamplesPerRev { samples_per_rev: u32 },
    /// The cutoff in Hz is not finite, not positive, or not below the Nyquist frequency.
    #[error(
        "cutoff {cutoff_hz} Hz must be positive and below the Nyquist frequency {nyquist_hz} Hz"
    )]
    CutoffHz { cutoff_hz: f64, nyquist_hz: f64 },
    /// The cutoff in engine orders is not finite, not positive, or not below Nyquist.
    #[error("cutoff {cutoff_orders} orders must be positive and below the Nyquist order {nyquist_orders}")]
    CutoffOrders {
        cutoff_orders: f64,
        nyquist_orders: f64,
    },
}

/// Why a zero-phase filtering call cannot run. Every variant carries the offending sizes.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FilterError {
    /// The input is too short for the requested padding or margins.
    #[error("input of {len} samples is too short; at least {min} samples are needed")]
    TooShort { len: usize, min: usize },
    /// The output buffer does not have the length the window yields.
    #[error("output buffer of channel {channel} holds {out_len} samples but the window yields {expected}")]
    OutputLength {
        channel: usize,
        out_len: usize,
        expected: usize,
    },
    /// The input channels of a multi-channel call differ in length.
    #[error("input channel {channel} has {len} samples but channel 0 has {expected}")]
    ChannelLength {
        channel: usize,
        len: usize,
        expected: usize,
    },
}

/// A cascade of second-order sections, each row `[b0, b1, b2, a0, a1, a2]` with `a0 == 1`.
///
/// A value of this type always comes from [`butter`] (or the helpers built on it), so it is a
/// stable filter of one to four sections.
#[derive(Debug, Clone, PartialEq)]
pub struct Sos {
    sections: Vec<[f64; 6]>,
}

/// A tiny complex number for the design and the frequency response.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Complex {
    re: f64,
    im: f64,
}

impl Complex {
    fn new(re: f64, im: f64) -> Self {
        Self { re, im }
    }

    fn mul(self, o: Self) -> Self {
        Self::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }

    fn div(self, o: Self) -> Self {
        let d = o.re * o.re + o.im * o.im;
        Self::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }

    fn scale(self, k: f64) -> Self {
        Self::new(self.re * k, self.im * k)
    }
}

/// Designs a digital Butterworth filter as second-order sections, like
/// `scipy.signal.butter(order, wn, btype, output='sos')`.
///
/// `wn` is the cutoff as a fraction of the Nyquist frequency; the gain there is exactly
/// -3 dB because the cutoff is pre-warped (`tan(pi * wn / 2)` in the bilinear convention
/// `s = (z - 1) / (z + 1)`, which is scipy's `fs = 2` convention scaled by a constant that
/// cancels). Conjugate pole pairs form the second-order sections in order of increasing pole
/// radius; an odd order puts the real pole in a leading first-order section with
/// `b2 == a2 == 0`. Every section has unity gain at DC (low-pass) or Nyquist (high-pass).
pub fn butter(order: u32, wn: f64, band: BandType) -> Result<Sos, DesignError> {
    if !(1..=MAX_ORDER).contains(&order) {
        return Err(DesignError::Order { order });
    }
    if !(wn.is_finite() && wn > 0.0 && wn < 1.0) {
        return Err(DesignError::Wn { wn });
    }
    let n = order as usize;
    let warped = (std::f64::consts::FRAC_PI_2 * wn).tan();
    // The analog prototype pole for index m is -exp(j * pi * m / (2 * order)).
    let analog_pole = |m: usize| -> Complex {
        let angle = std::f64::consts::PI * m as f64 / (2.0 * order as f64);
        let p = Complex::new(-angle.cos(), -angle.sin());
        match band {
            BandType::LowPass => p.scale(warped),
            BandType::HighPass => Complex::new(warped, 0.0).div(p),
        }
    };

    // Each section's gain is computed from its rounded denominator rather than from the
    // analog pole, so that the implemented filter has unity gain at DC or Nyquist to rounding
    // even for tiny cutoffs, where 1 + a1 + a2 is small. Whenever such a sum is small, both of
    // its additions are exact by Sterbenz's lemma.
    let mut sections = Vec::with_capacity(n.div_ceil(2));
    if n % 2 == 1 {
        // The real pole lies at -warped for both band types.
        let p = analog_pole(0).re;
        let a1 = -(1.0 + p) / (1.0 - p);
        let row = match band {
            BandType::LowPass => {
                let g = (1.0 + a1) / 2.0;
                [g, g, 0.0, 1.0, a1, 0.0]
            }
            BandType::HighPass => {
                let g = (1.0 - a1) / 2.0;
                [g, -g, 0.0, 1.0, a1, 0.0]
            }
        };
        sections.push(row);
    }
    // The positive indices m of the conjugate pairs share the parity of order + 1; a larger m
    // puts the pole closer to the imaginary axis and so, after the transform, closer to the
    // unit circle.
    let mut m = 1 + n % 2;
    while m < n {
        let p = analog_pole(m);
        let mag2 = p.re * p.re + p.im * p.im;
        // The bilinear transform of s^2 - 2 Re(p) s + |p|^2, normalised so that a0 == 1.
        let d = 1.0 - 2.0 * p.re + mag2;
        let a1 = 2.0 * (mag2 - 1.0) / d;
        let a2 = (1.0 + 2.0 * p.re + mag2) / d;
        let row = match band {
            BandType::LowPass => {
                let g = ((1.0 + a1) + a2) / 4.0;
                [g, 2.0 * g, g, 1.0, a1, a2]
            }
            BandType::HighPass => {
                let g = ((1.0 - a1) + a2) / 4.0;
                [g, -2.0 * g, g, 1.0, a1, a2]
            }
        };
        sections.push(row);
        m += 2;
    }
    Ok(Sos { sections })
}

/// Designs a low-pass Butterworth filter for a signal sampled in the crank-angle domain, with
/// the cutoff given in Hz at a given shaft speed.
///
/// The equivalent time-domain sampling rate is `fs = speed_rpm / 60 * samples_per_rev` and
/// `wn = cutoff_hz / (fs / 2)`. A cutoff at or above the Nyquist frequency is an error.
pub fn design_lowpass_for_speed(
    order: u32,
    cutoff_hz: f64,
    samples_per_rev: u32,
    speed_rpm: f64,
) -> Result<Sos, DesignError> {
    if !(speed_rpm.is_finite() && speed_rpm > 0.0) {
        return Err(DesignError::Speed { speed_rpm });
    }
    if samples_per_rev == 0 {
        return Err(DesignError::SamplesPerRev { samples_per_rev });
    }
    let fs = speed_rpm / 60.0 * f64::from(samples_per_rev);
    let nyquist_hz = fs / 2.0;
    let wn = cutoff_hz / nyquist_hz;
    if !(wn.is_finite() && wn > 0.0 && wn < 1.0) {
        return Err(DesignError::CutoffHz {
            cutoff_hz,
            nyquist_hz,
        });
    }
    butter(order, wn, BandType::LowPass)
}

/// Designs a low-pass Butterworth filter with the cutoff given in engine orders (cycles per
/// revolution), independent of speed: `wn = cutoff_orders / (samples_per_rev / 2)`.
/// A cutoff at or above the Nyquist order is an error.
pub fn design_lowpass_orders(
    order: u32,
    cutoff_orders: f64,
    samples_per_rev: u32,
) -> Result<Sos, DesignError> {
    if samples_per_rev == 0 {
        return Err(DesignError::SamplesPerRev { samples_per_rev });
    }
    let nyquist_orders = f64::from(samples_per_rev) / 2.0;
    let wn = cutoff_orders / nyquist_orders;
    if !(wn.is_finite() && wn > 0.0 && wn < 1.0) {
        return Err(DesignError::CutoffOrders {
            cutoff_orders,
            nyquist_orders,
        });
    }
    butter(order, wn, BandType::LowPass)
}

/// One step of a transposed direct form II section: returns the output and updates the state.
#[inline(always)]
fn tdf2_step(c: &[f64; 6], z: &mut [f64; 2], x: f64) -> f64 {
    let y = c[0] * x + z[0];
    z[0] = (c[1] * x + z[1]) - c[4] * y;
    z[1] = c[2] * x - c[5] * y;
    y
}

/// The state of one section for `N` channels, each state variable across the channels in one
/// array, so that a step is one vector operation per term when the channels fit a register.
#[derive(Clone, Copy)]
struct LaneState<const N: usize> {
    z0: [f64; N],
    z1: [f64; N],
}

/// One step of a whole cascade of `S` sections for `N` independent channels at once: per
/// channel [`tdf2_step`] itself.
#[inline(always)]
fn cascade_step_multi<const S: usize, const N: usize>(
    coef: &[[f64; 6]; S],
    z: &mut [LaneState<N>; S],
    v: &mut [f64; N],
) {
    for (c, zs) in coef.iter().zip(z.iter_mut()) {
        for ((v, z0), z1) in v.iter_mut().zip(&mut zs.z0).zip(&mut zs.z1) {
            let mut z = [*z0, *z1];
            *v = tdf2_step(c, &mut z, *v);
            [*z0, *z1] = z;
        }
    }
}

/// The steady-state initial conditions of a cascade for a unit step, like
/// `scipy.signal.sosfilt_zi`: each section's `lfilter_zi`, scaled by the DC gain of the
/// sections before it.
fn cascade_zi(sections: &[[f64; 6]], out: &mut [[f64; 2]]) {
    let mut scale = 1.0;
    for (c, zi) in sections.iter().zip(out.iter_mut()) {
        let [b0, b1, b2, a0, a1, a2] = *c;
        // The solution of (I - A^T) zi = b[1..] - a[1..] * b0 for a normalised section, in the
        // closed form of the steady state under a unit input: y = H(1), z0 = y - b0,
        // z1 = b2 - a2 * y.
        let gain = (b0 + b1 + b2) / (a0 + a1 + a2);
        let z0 = (b1 + b2 - b0 * (a1 + a2)) / (1.0 + a1 + a2);
        let z1 = b2 - a2 * (b0 + z0);
        *zi = [scale * z0, scale * z1];
        scale *= gain;
    }
}

/// The largest pole radius of a section's denominator `z^2 + a1 z + a2`.
fn section_pole_radius(c: &[f64; 6]) -> f64 {
    let (a1, a2) = (c[4], c[5]);
    let disc = a1 * a1 - 4.0 * a2;
    if disc < 0.0 {
        a2.sqrt()
    } else {
        let s = disc.sqrt();
        ((-a1 + s) / 2.0).abs().max(((-a1 - s) / 2.0).abs())
    }
}

/// Samples beyond which `settle_len` stops simulating and doubles the radius estimate instead.
const SETTLE_SIMULATION_CAP: usize = 4_000_000;

impl Sos {
    /// The sections, each row `[b0, b1, b2, a0, a1, a2]` with `a0 == 1`.
    pub fn sections(&self) -> &[[f64; 6]] {
        &self.sections
    }

    /// The filter order (the number of poles).
    pub fn order(&self) -> usize {
        self.sections
            .iter()
            .map(|c| if c[5] == 0.0 && c[2] == 0.0 { 1 } else { 2 })
            .sum()
    }

    /// The complex frequency response `H(e^{jw})` of the cascade as `(re, im)`, with `w` in
    /// radians per sample (`pi` is Nyquist).
    pub fn response(&self, w_rad_per_sample: f64) -> (f64, f64) {
        let w = w_rad_per_sample;
        let e1 = Complex::new(w.cos(), -w.sin());
        let e2 = Complex::new((2.0 * w).cos(), -(2.0 * w).sin());
        let mut h = Complex::new(1.0, 0.0);
        for c in &self.sections {
            let num = Complex::new(
                c[0] + c[1] * e1.re + c[2] * e2.re,
                c[1] * e1.im + c[2] * e2.im,
            );
            let den = Complex::new(
                c[3] + c[4] * e1.re + c[5] * e2.re,
                c[4] * e1.im + c[5] * e2.im,
            );
            h = h.mul(num.div(den));
        }
        (h.re, h.im)
    }

    /// Causal filtering from a zero initial state, like `scipy.signal.sosfilt(sos, x)`.
    /// An empty input gives an empty output.
    pub fn sosfilt(&self, x: &[f64]) -> Vec<f64> {
        let mut z = vec![[0.0; 2]; self.sections.len()];
        x.iter()
            .map(|&xi| {
                let mut v = xi;
                for (c, zs) in self.sections.iter().zip(z.iter_mut()) {
                    v = tdf2_step(c, zs, v);
                }
                v
            })
            .collect()
    }

    /// The steady-state initial conditions for a unit step input, one `[z0, z1]` per section,
    /// like `scipy.signal.sosfilt_zi(sos)`. Scaled by a constant input value they start the
    /// filter as if that value had been applied forever.
    pub fn sosfilt_zi(&self) -> Vec<[f64; 2]> {
        let mut zi = vec![[0.0; 2]; self.sections.len()];
        cascade_zi(&self.sections, &mut zi);
        zi
    }

    /// The padding length scipy's `sosfiltfilt` uses by default:
    /// `3 * (2 * sections + 1 - min(count(b2 == 0), count(a2 == 0)))`.
    pub fn padlen(&self) -> usize {
        let b2_zero = self.sections.iter().filter(|c| c[2] == 0.0).count();
        let a2_zero = self.sections.iter().filter(|c| c[5] == 0.0).count();
        3 * (2 * self.sections.len() + 1 - b2_zero.min(a2_zero))
    }

    /// Zero-phase filtering of a whole record, exactly like `scipy.signal.sosfiltfilt(sos, x)`
    /// with its defaults: an odd extension of [`Sos::padlen`] samples at both ends, a forward
    /// pass started in the steady state of the first padded sample, and a backward pass
    /// started in the steady state of the last forward output.
    ///
    /// Like scipy, it needs more than `padlen` samples; a shorter input (including an empty
    /// one) returns [`FilterError::TooShort`] rather than an unfiltered copy.
    pub fn sosfiltfilt(&self, x: &[f64]) -> Result<Vec<f64>, FilterError> {
        let edge = self.padlen();
        let n = x.len();
        if n <= edge {
            return Err(FilterError::TooShort {
                len: n,
                min: edge + 1,
            });
        }
        let (first, last) = match (x.first(), x.last()) {
            (Some(&f), Some(&l)) => (f, l),
            _ => {
                return Err(FilterError::TooShort {
                    len: n,
                    min: edge + 1,
                })
            }
        };
        // The odd extension: 2 * x[0] - x[edge..0], x, 2 * x[n-1] - x[n-2..n-2-edge].
        let mut ext = Vec::with_capacity(n + 2 * edge);
        ext.extend(x[1..=edge].iter().rev().map(|&v| 2.0 * first - v));
        ext.extend_from_slice(x);
        ext.extend(x[n - 1 - edge..n - 1].iter().rev().map(|&v| 2.0 * last - v));
        let mut out = vec![0.0; n];
        let mut scratch = Vec::new();
        self.filtfilt_window(&ext, edge, &mut out, &mut scratch)?;
        Ok(out)
    }

    /// The number of samples after which the transients of the cascade have decayed below
    /// `rel_tol`: the zero-input response from any unit initial state, and the impulse
    /// response relative to its l1 norm (the largest output a unit-bounded input can give).
    ///
    /// The base estimate comes from the largest pole radius `r`: `ln(rel_tol) / ln(r)`.
    /// Because cascaded sections and resonant pole pairs can make the transient start larger
    /// than one, the responses are then simulated over three times that length and the last
    /// sample above `rel_tol` is taken if it lies later. The result is the look-ahead margin
    /// [`Sos::filtfilt_window`] needs. A `rel_tol` of 1 or more gives 0; a non-positive or NaN
    /// `rel_tol` is treated as the smallest positive `f64`. When the simulation would exceed
    /// four million samples (cutoffs below about 1e-5 of Nyquist) it is skipped and twice the
    /// radius estimate is returned.
    pub fn settle_len(&self, rel_tol: f64) -> usize {
        if rel_tol >= 1.0 {
            return 0;
        }
        let tol = if rel_tol > 0.0 {
            rel_tol
        } else {
            f64::MIN_POSITIVE
        };
        let r_max = self
            .sections
            .iter()
            .map(section_pole_radius)
            .fold(0.0_f64, f64::max);
        if r_max.is_nan() || r_max >= 1.0 {
            // A marginally stable or unstable cascade never settles; butter never makes one.
            return usize::MAX;
        }
        let base = if r_max > 0.0 {
            // The float-to-integer cast saturates, so a huge estimate cannot wrap.
            (tol.ln() / r_max.ln()).ceil() as usize
        } else {
            0
        };
        let horizon = base.saturating_mul(3).saturating_add(64);
        if horizon > SETTLE_SIMULATION_CAP {
            return base.saturating_mul(2);
        }
        base.max(self.simulated_settle_len(tol, horizon))
    }

    /// The index after the last sample, within `horizon`, where any of the transients that
    /// [`Sos::settle_len`] describes exceeds `tol`.
    fn simulated_settle_len(&self, tol: f64, horizon: usize) -> usize {
        let ns = self.sections.len();
        let mut last_above = 0;
        // The impulse response, first to find its l1 norm and then to compare against it.
        let mut l1 = 0.0;
        for pass in 0..2 {
            let mut z = [[0.0; 2]; MAX_SECTIONS];
            for n in 0..horizon {
                let mut v = if n == 0 { 1.0 } else { 0.0 };
                for (c, zs) in self.sections.iter().zip(z.iter_mut()) {
                    v = tdf2_step(c, zs, v);
                }
                if pass == 0 {
                    l1 += v.abs();
                } else if v.abs() > tol * l1 {
                    last_above = n + 1;
                }
            }
        }
        // The zero-input responses from each unit state.
        for k in 0..2 * ns {
            let mut z = [[0.0; 2]; MAX_SECTIONS];
            if let Some(zs) = z.get_mut(k / 2) {
                zs[k % 2] = 1.0;
            }
            for n in 0..horizon {
                let mut v = 0.0;
                for (c, zs) in self.sections.iter().zip(z.iter_mut()) {
                    v = tdf2_step(c, zs, v);
                }
                if v.abs() > tol {
                    last_above = n + 1;
                }
            }
        }
        last_above
    }

    /// Zero-phase filtering of one window of a continuous signal, without allocating once
    /// `scratch` has grown to `x.len() - margin` samples.
    ///
    /// `x` holds the wanted stretch plus `margin` samples before and after it, and `out`
    /// receives the wanted stretch, so `out.len()` must be `x.len() - 2 * margin`. The forward
    /// pass starts at `x[0]` in the steady state for `x[0]`; the backward pass starts at the
    /// end in the steady state for its first value. With `margin >= self.settle_len(1e-12)`
    /// the result equals the ideal zero-phase filter of the infinite signal to about 1e-9
    /// relative, so consecutive windows join without a transient.
    ///
    /// An `x` shorter than `2 * margin` gives [`FilterError::TooShort`], a wrongly sized `out`
    /// gives [`FilterError::OutputLength`]; in both cases `out` is left untouched. An empty
    /// wanted stretch is not an error and does nothing.
    pub fn filtfilt_window(
        &self,
        x: &[f64],
        margin: usize,
        out: &mut [f64],
        scratch: &mut Vec<f64>,
    ) -> Result<(), FilterError> {
        self.filtfilt_window_multi::<1>([x], margin, [out], scratch)
    }

    /// [`Sos::filtfilt_window`] for `N` independent channels of equal length at once.
    ///
    /// The channels are interleaved sample by sample, so the processor overlaps their
    /// dependency chains; each channel undergoes exactly the same operations as in the
    /// single-channel routine, so the results agree bit for bit. `scratch` grows to
    /// `N * (len - margin)` samples. Besides the errors of the single-channel routine,
    /// channels of unequal length give [`FilterError::ChannelLength`].
    pub fn filtfilt_window_multi<const N: usize>(
        &self,
        x: [&[f64]; N],
        margin: usize,
        out: [&mut [f64]; N],
        scratch: &mut Vec<f64>,
    ) -> Result<(), FilterError> {
        let len = match x.first() {
            Some(x0) => x0.len(),
            None => return Ok(()),
        };
        for (channel, xc) in x.iter().enumerate() {
            if xc.len() != len {
                return Err(FilterError::ChannelLength {
                    channel,
                    len: xc.len(),
                    expected: len,
                });
            }
        }
        let min = margin.saturating_mul(2);
        if len < min {
            return Err(FilterError::TooShort { len, min });
        }
        let expected = len - min;
        for (channel, oc) in out.iter().enumerate() {
            if oc.len() != expected {
                return Err(FilterError::OutputLength {
                    channel,
                    out_len: oc.len(),
                    expected,
                });
            }
        }
        if expected == 0 {
            return Ok(());
        }
        let need = N * (len - margin);
        if scratch.len() < need {
            scratch.resize(need, 0.0);
        }
        let scratch = &mut scratch[..need];
        match self.sections.as_slice() {
            [s0] => zero_phase_best::<1, N>(&[*s0], x, margin, out, scratch),
            [s0, s1] => zero_phase_best::<2, N>(&[*s0, *s1], x, margin, out, scratch),
            [s0, s1, s2] => zero_phase_best::<3, N>(&[*s0, *s1, *s2], x, margin, out, scratch),
            [s0, s1, s2, s3] => {
                zero_phase_best::<4, N>(&[*s0, *s1, *s2, *s3], x, margin, out, scratch)
            }
            // A Sos always has one to four sections; an empty cascade would be the identity.
            _ => {
                for (xc, oc) in x.iter().zip(out) {
                    oc.copy_from_slice(&xc[margin..len - margin]);
                }
            }
        }
        Ok(())
    }
}

/// The zero-phase kernel built for the widest vector unit the processor has: with AVX2 the
/// four channels of a step are one 256-bit operation per term. Both builds do the same
/// operations in the same order (Rust never fuses a multiply and an add on its own), so the
/// results agree bit for bit.
fn zero_phase_best<const S: usize, const N: usize>(
    coef: &[[f64; 6]; S],
    x: [&[f64]; N],
    margin: usize,
    out: [&mut [f64]; N],
    scratch: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2, the only feature the function is built for.
        unsafe { zero_phase_avx2::<S, N>(coef, x, margin, out, scratch) };
        return;
    }
    zero_phase::<S, N>(coef, x, margin, out, scratch)
}

/// [`zero_phase`] compiled for AVX2. Unsafe to call unless the processor has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn zero_phase_avx2<const S: usize, const N: usize>(
    coef: &[[f64; 6]; S],
    x: [&[f64]; N],
    margin: usize,
    out: [&mut [f64]; N],
    scratch: &mut [f64],
) {
    zero_phase::<S, N>(coef, x, margin, out, scratch)
}

/// The zero-phase kernel for `S` sections and `N` channels. The caller has checked that every
/// `x[ch]` has the same length `len > 2 * margin`, every `out[ch]` has `len - 2 * margin`
/// samples, and `scratch` has `N * (len - margin)`.
#[inline(always)]
fn zero_phase<const S: usize, const N: usize>(
    coef: &[[f64; 6]; S],
    x: [&[f64]; N],
    margin: usize,
    out: [&mut [f64]; N],
    scratch: &mut [f64],
) {
    let len = scratch.len() / N + margin;
    let mut zi = [[0.0; 2]; S];
    cascade_zi(coef, &mut zi);
    let mut z = [LaneState {
        z0: [0.0; N],
        z1: [0.0; N],
    }; S];

    // The forward pass starts in the steady state for the first sample.
    for (ch, xc) in x.iter().enumerate() {
        let x0 = xc[0];
        for (zs, zi) in z.iter_mut().zip(&zi) {
            zs.z0[ch] = zi[0] * x0;
            zs.z1[ch] = zi[1] * x0;
        }
    }
    // The leading margin only advances the state.
    (0..margin).for_each(|i| {
        let mut v: [f64; N] = std::array::from_fn(|ch| x[ch][i]);
        cascade_step_multi(coef, &mut z, &mut v);
    });
    // The rest is stored for the backward pass, channels interleaved.
    for (i, dst) in (margin..len).zip(scratch.chunks_exact_mut(N)) {
        let mut v: [f64; N] = std::array::from_fn(|ch| x[ch][i]);
        cascade_step_multi(coef, &mut z, &mut v);
        dst.copy_from_slice(&v);
    }

    // The backward pass starts in the steady state for the last forward output.
    let last_start = scratch.len() - N;
    for ch in 0..N {
        let y0 = scratch[last_start + ch];
        for s in 0..S {
            z[s].z0[ch] = zi[s][0] * y0;
            z[s].z1[ch] = zi[s][1] * y0;
        }
    }
    let wanted = len - 2 * margin;
    let (middle, tail) = scratch.split_at(wanted * N);
    // The trailing margin only advances the state.
    for src in tail.chunks_exact(N).rev() {
        let mut v = [0.0; N];
        v.copy_from_slice(src);
        cascade_step_multi(coef, &mut z, &mut v);
    }
    // The wanted stretch is written out.
    for (j, src) in middle.chunks_exact(N).enumerate().rev() {
        let mut v = [0.0; N];
        v.copy_from_slice(src);
        cascade_step_multi(coef, &mut z, &mut v);
        for ch in 0..N {
            out[ch][j] = v[ch];
        }
    }
}

#[cfg(test)]
mod tests;
