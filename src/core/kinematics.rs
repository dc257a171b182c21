//! Exact slider-crank kinematics: cylinder volume V(theta) and dV/dtheta.
//!
//! The crank angle `theta` is measured from the piston's top dead centre (the minimum of the
//! volume). With a piston-pin offset `e` the crank is not vertical at TDC: it stands at
//! `phi0 = asin(e / (l + r))` from the cylinder axis, and `theta = phi - phi0`. The swept
//! volume is then `A * (sqrt((l + r)^2 - e^2) - sqrt((l - r)^2 - e^2))`, slightly more than
//! `A * 2r`, and bottom dead centre is not exactly at 180 deg. V(theta) is periodic in 360 deg,
//! so V(-180) = V(180) and V(-360) = V(360) hold exactly for any offset.

use thiserror::Error;

/// Engine geometry of one cylinder, in SI units.
///
/// Build it with [`Geometry::new`], which checks that the linkage can be assembled; a value of
/// this type is therefore always a possible slider-crank.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    bore_m: f64,
    crank_radius_m: f64,
    conrod_m: f64,
    pin_offset_m: f64,
    compression_ratio: f64,
    /// Crank angle from the cylinder axis at TDC (rad).
    phi0_rad: f64,
    piston_area_m2: f64,
    displacement_m3: f64,
    clearance_m3: f64,
    /// Piston position (crank centre to pin, along the axis) at TDC (m).
    x_tdc_m: f64,
    /// Crevice volume (m^3): the top-land and ring-pack volume that holds gas at the wall
    /// temperature and the cylinder's pressure. It adds nothing to V(theta); only the TDC model
    /// fit uses it. Zero unless set with [`Geometry::with_crevice_volume_cm3`].
    crevice_m3: f64,
}

/// Why a geometry cannot be built. Every variant carries the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    #[error("bore {bore_mm} mm must be positive and finite")]
    Bore { bore_mm: f64 },
    #[error("stroke {stroke_mm} mm must be positive and finite")]
    Stroke { stroke_mm: f64 },
    #[error("connecting rod {conrod_mm} mm must exceed the crank radius {crank_radius_mm} mm plus the pin offset {pin_offset_mm} mm")]
    Conrod {
        conrod_mm: f64,
        crank_radius_mm: f64,
        pin_offset_mm: f64,
    },
    #[error("compression ratio {compression_ratio} must be finite and greater than 1")]
    CompressionRatio { compression_ratio: f64 },
    #[error("pin offset {pin_offset_mm} mm must be finite")]
    PinOffset { pin_offset_mm: f64 },
    #[error("crevice volume {crevice_volume_cm3} cm^3 must be finite, not negative and smaller than the clearance volume {clearance_volume_cm3} cm^3")]
    Crevice {
        crevice_volume_cm3: f64,
        clearance_volume_cm3: f64,
    },
}

impl Geometry {
    /// Builds a geometry from the usual catalogue values in millimetres.
    pub fn new(
        bore_mm: f64,
        stroke_mm: f64,
        conrod_mm: f64,
        pin_offset_mm: f64,
        compression_ratio: f64,
    ) -> Result<Self, GeometryError> {
        if !(bore_mm.is_finite() && bore_mm > 0.0) {
            return Err(GeometryError::Bore { bore_mm });
        }
        if !(stroke_mm.is_finite() && stroke_mm > 0.0) {
            return Err(GeometryError::Stroke { stroke_mm });
        }
        if !pin_offset_mm.is_finite() {
            return Err(GeometryError::PinOffset { pin_offset_mm });
        }
        let r_mm = stroke_mm / 2.0;
        if !(conrod_mm.is_finite() && conrod_mm > r_mm + pin_offset_mm.abs()) {
            return Err(GeometryError::Conrod {
                conrod_mm,
                crank_radius_mm: r_mm,
                pin_offset_mm,
            });
        }
        if !(compression_ratio.is_finite() && compression_ratio > 1.0) {
            return Err(GeometryError::CompressionRatio { compression_ratio });
        }
        let bore_m = bore_mm * 1e-3;
        let r = r_mm * 1e-3;
        let l = conrod_mm * 1e-3;
        let e = pin_offset_mm * 1e-3;
        let area = std::f64::consts::PI / 4.0 * bore_m * bore_m;
        let x_tdc = ((l + r).powi(2) - e * e).sqrt();
        let x_bdc = ((l - r).powi(2) - e * e).sqrt();
        let displacement = area * (x_tdc - x_bdc);
        let clearance = displacement / (compression_ratio - 1.0);
        Ok(Geometry {
            bore_m,
            crank_radius_m: r,
            conrod_m: l,
            pin_offset_m: e,
            compression_ratio,
            phi0_rad: (e / (l + r)).asin(),
            piston_area_m2: area,
            displacement_m3: displacement,
            clearance_m3: clearance,
            x_tdc_m: x_tdc,
            crevice_m3: 0.0,
        })
    }

    /// The same geometry with a crevice volume (cm^3), for example the top-land volume from
    /// the piston drawing. Refused unless it is finite, not negative and smaller than the
    /// clearance volume; 0 (the default) means no crevice is known.
    pub fn with_crevice_volume_cm3(self, crevice_volume_cm3: f64) -> Result<Self, GeometryError> {
        let crevice_m3 = crevice_volume_cm3 * 1e-6;
        if !(crevice_m3.is_finite() && crevice_m3 >= 0.0 && crevice_m3 < self.clearance_m3) {
            return Err(GeometryError::Crevice {
                crevice_volume_cm3,
                clearance_volume_cm3: self.clearance_m3 * 1e6,
            });
        }
        Ok(Geometry { crevice_m3, ..self })
    }

    pub fn bore_m(&self) -> f64 {
        self.bore_m
    }
    pub fn crank_radius_m(&self) -> f64 {
        self.crank_radius_m
    }
    pub fn conrod_m(&self) -> f64 {
        self.conrod_m
    }
    pub fn pin_offset_m(&self) -> f64 {
        self.pin_offset_m
    }
    pub fn compression_ratio(&self) -> f64 {
        self.compression_ratio
    }
    pub fn piston_area_m2(&self) -> f64 {
        self.piston_area_m2
    }
    /// Swept volume of one cylinder (m^3).
    pub fn displacement_m3(&self) -> f64 {
        self.displacement_m3
    }
    /// Clearance (TDC) volume of one cylinder (m^3).
    pub fn clearance_m3(&self) -> f64 {
        self.clearance_m3
    }
    /// Crevice volume of one cylinder (m^3); 0 when none is known.
    pub fn crevice_m3(&self) -> f64 {
        self.crevice_m3
    }

    /// Piston position x (crank centre to pin, along the cylinder axis) and dx/dphi.
    #[inline]
    fn position(&self, theta_deg: f64) -> (f64, f64) {
        let phi = theta_deg.to_radians() + self.phi0_rad;
        let (s, c) = phi.sin_cos();
        let r = self.crank_radius_m;
        let l = self.conrod_m;
        let y = r * s - self.pin_offset_m;
        let root = (l * l - y * y).sqrt();
        let x = r * c + root;
        let dx = -r * s - y * r * c / root;
        (x, dx)
    }

    /// Cylinder volume (m^3) at crank angle `theta_deg` from TDC.
    #[inline]
    pub fn volume_m3(&self, theta_deg: f64) -> f64 {
        let (x, _) = self.position(theta_deg);
        self.clearance_m3 + self.piston_area_m2 * (self.x_tdc_m - x)
    }

    /// dV/dtheta (m^3 per degree) at crank angle `theta_deg` from TDC.
    #[inline]
    pub fn dvolume_m3_per_deg(&self, theta_deg: f64) -> f64 {
        let (_, dx) = self.position(theta_deg);
        -self.piston_area_m2 * dx * std::f64::consts::PI / 180.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo() -> Geometry {
        Geometry::new(86.0, 86.0, 145.0, 0.0, 16.5).unwrap()
    }

    /// The accessors give back the constructor's values in SI units (mutation testing found
    /// them unchecked by this file's tests).
    #[test]
    fn the_accessors_give_the_geometry_in_si_units() {
        let g = Geometry::new(86.0, 75.0, 118.0, 0.8, 21.2).unwrap();
        for (got, want) in [
            (g.bore_m(), 0.086),
            (g.crank_radius_m(), 0.0375),
            (g.conrod_m(), 0.118),
            (g.pin_offset_m(), 0.0008),
            (g.compression_ratio(), 21.2),
        ] {
            assert!((got - want).abs() < 1e-15, "{got} vs {want}");
        }
    }

    #[test]
    fn tdc_and_bdc_volumes_match_compression_ratio() {
        let g = demo();
        let v_tdc = g.volume_m3(0.0);
        let v_bdc = g.volume_m3(180.0);
        assert!((v_tdc - g.clearance_m3()).abs() < 1e-15);
        assert!(((v_bdc / v_tdc) - 16.5).abs() < 1e-9);
        let vd = std::f64::consts::PI / 4.0 * 0.086f64.powi(2) * 0.086;
        assert!((g.displacement_m3() - vd).abs() < 1e-12);
    }

    #[test]
    fn derivative_matches_central_difference() {
        for g in [
            demo(),
            Geometry::new(86.0, 86.0, 145.0, 12.0, 16.5).unwrap(),
        ] {
            for i in -72..72 {
                let th = i as f64 * 5.0 + 0.37;
                let h = 1e-4;
                let fd = (g.volume_m3(th + h) - g.volume_m3(th - h)) / (2.0 * h);
                let an = g.dvolume_m3_per_deg(th);
                assert!(
                    (fd - an).abs() < 1e-9 * g.displacement_m3(),
                    "{th}: {fd} {an}"
                );
            }
        }
    }

    #[test]
    fn pin_offset_keeps_tdc_at_zero_and_cycle_closed() {
        let g = Geometry::new(86.0, 86.0, 145.0, 15.0, 16.5).unwrap();
        assert!(g.dvolume_m3_per_deg(0.0).abs() < 1e-15);
        assert!((g.volume_m3(0.0) - g.clearance_m3()).abs() < 1e-15);
        assert!((g.volume_m3(-180.0) - g.volume_m3(180.0)).abs() < 1e-18);
        assert!((g.volume_m3(-360.0) - g.volume_m3(360.0)).abs() < 1e-18);
        // Swept volume with offset exceeds area * stroke.
        assert!(g.displacement_m3() > g.piston_area_m2() * 0.086);
        // The maximum volume is the clearance plus the swept volume.
        let vmax = (0..36000)
            .map(|i| g.volume_m3(i as f64 * 0.01))
            .fold(f64::MIN, f64::max);
        assert!((vmax - g.clearance_m3() - g.displacement_m3()).abs() < 1e-12);
    }

    #[test]
    fn impossible_geometry_is_refused() {
        assert!(matches!(
            Geometry::new(86.0, 90.0, 30.0, 0.0, 16.0),
            Err(GeometryError::Conrod { .. })
        ));
        assert!(Geometry::new(-1.0, 90.0, 150.0, 0.0, 16.0).is_err());
        assert!(Geometry::new(86.0, 90.0, 150.0, 0.0, 1.0).is_err());
        assert!(Geometry::new(86.0, f64::NAN, 150.0, 0.0, 16.0).is_err());
    }

    #[test]
    fn crevice_volume_is_checked_and_leaves_the_volume_alone() {
        let g = demo();
        assert_eq!(g.crevice_m3(), 0.0);
        let c = g.with_crevice_volume_cm3(0.6).unwrap();
        assert!((c.crevice_m3() - 0.6e-6).abs() < 1e-18);
        assert_eq!(c.volume_m3(10.0), g.volume_m3(10.0));
        assert_eq!(g.with_crevice_volume_cm3(0.0).unwrap(), g);
        let vc_cm3 = g.clearance_m3() * 1e6;
        for bad in [-0.1, f64::NAN, f64::INFINITY, vc_cm3, 2.0 * vc_cm3] {
            assert!(
                matches!(
                    g.with_crevice_volume_cm3(bad),
                    Err(GeometryError::Crevice { .. })
                ),
                "{bad}"
            );
        }
    }
}
