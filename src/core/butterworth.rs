//! Butterworth design and zero-phase filtering (stub until the filter work lands).

#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    #[error("bad wn {0}")]
    Wn(f64),
}

#[derive(Debug, Clone)]
pub struct Sos {
    sections: Vec<[f64; 6]>,
}

pub fn design_lowpass_for_speed(
    _order: u32,
    _cutoff_hz: f64,
    _samples_per_rev: usize,
    _speed_rpm: f64,
) -> Result<Sos, DesignError> {
    Ok(Sos { sections: vec![] })
}

pub fn design_lowpass_orders(
    _order: u32,
    _cutoff_orders: f64,
    _samples_per_rev: usize,
) -> Result<Sos, DesignError> {
    Ok(Sos { sections: vec![] })
}

impl Sos {
    pub fn settle_len(&self, _rel_tol: f64) -> usize {
        self.sections.len()
    }
    pub fn filtfilt_window(&self, x: &[f64], margin: usize, out: &mut [f64], _s: &mut Vec<f64>) {
        out.copy_from_slice(&x[margin..x.len() - margin]);
    }
}
