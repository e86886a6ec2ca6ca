//! Closed-form physics: wind profile, thresholds, flux laws, drag, settling.
//!
//! Every formula here is a pure function with SI units in its arguments, so it can be
//! checked against `shared/physics/REFERENCE.md` one number at a time. Values are `f64`
//! (setup-time work); the per-step kernels in [`crate::flight`] use `f32` like the GPU.

use serde::{Deserialize, Serialize};

/// Gravitational acceleration (m s⁻²).
pub const GRAVITY: f64 = 9.81;
/// Von Kármán constant.
pub const KARMAN: f64 = 0.40;
/// Reference grain diameter of Bagnold's flux law (m).
pub const BAGNOLD_D_REF: f64 = 0.25e-3;

/// Material constants of grains and air.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Materials {
    /// Grain (quartz) density, kg m⁻³.
    pub grain_density_kg_m3: f64,
    /// Air density, kg m⁻³.
    pub air_density_kg_m3: f64,
    /// Kinematic viscosity of air, m² s⁻¹.
    pub air_kinematic_viscosity_m2_s: f64,
    /// Bed porosity in [0, 1): bulk density is (1 − p) ρs.
    pub bed_porosity: f64,
}

impl Default for Materials {
    fn default() -> Self {
        Self {
            grain_density_kg_m3: 2650.0,
            air_density_kg_m3: 1.225,
            air_kinematic_viscosity_m2_s: 1.48e-5,
            bed_porosity: 0.40,
        }
    }
}

impl Materials {
    /// Bulk density of the bed, kg m⁻³.
    pub fn bulk_density(&self) -> f64 {
        (1.0 - self.bed_porosity) * self.grain_density_kg_m3
    }
}

/// Law for the fluid threshold friction velocity u*t.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum ThresholdLaw {
    /// Bagnold (1941): u*t = A √((ρs−ρa)/ρa · g d), A = 0.1.
    #[default]
    Bagnold,
    /// Shao & Lu (2000) with cohesion: u*t = √(A_N ((ρs/ρa) g d + γ/(ρa d))).
    ShaoLu,
}

/// Bagnold's fluid-threshold constant A.
pub const BAGNOLD_A_FLUID: f64 = 0.10;
/// Bagnold's impact-threshold constant A (≈ 0.8 of the fluid value).
pub const BAGNOLD_A_IMPACT: f64 = 0.08;
/// Shao & Lu constants.
pub const SHAO_LU_AN: f64 = 0.0123;
/// Shao & Lu cohesion γ, kg s⁻².
pub const SHAO_LU_GAMMA: f64 = 3.0e-4;

/// Fluid threshold friction velocity (m s⁻¹) for grain diameter `d` (m).
pub fn threshold_friction_velocity(law: ThresholdLaw, d: f64, m: &Materials) -> f64 {
    let (rs, ra) = (m.grain_density_kg_m3, m.air_density_kg_m3);
    match law {
        ThresholdLaw::Bagnold => BAGNOLD_A_FLUID * ((rs - ra) / ra * GRAVITY * d).sqrt(),
        ThresholdLaw::ShaoLu => (SHAO_LU_AN * (rs / ra * GRAVITY * d + SHAO_LU_GAMMA / (ra * d))).sqrt(),
    }
}

/// Impact (cessation) threshold: 0.8 of the fluid threshold (Bagnold's 0.08/0.10).
pub fn impact_threshold(fluid_threshold: f64) -> f64 {
    fluid_threshold * (BAGNOLD_A_IMPACT / BAGNOLD_A_FLUID)
}

/// Saturated saltation mass flux law q(u*), kg m⁻¹ s⁻¹.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum FluxLaw {
    /// Bagnold (1941), the paper's q ∝ u*³: q = C √(d/D) (ρa/g) u*³, C = 1.8. No threshold term.
    #[default]
    Bagnold,
    /// Kawamura (1951): q = 2.78 (ρa/g)(u* − u*t)(u* + u*t)².
    Kawamura,
    /// Kok et al. (2012) eq. 2.34, linear in excess stress: q = 5 (ρa/g) u*it (u*² − u*it²).
    Kok2012,
}

/// Flux (kg m⁻¹ s⁻¹) of `law` at friction velocity `u_star` for grain `d`, fluid threshold `u_t`.
/// Zero at or below the threshold the law uses.
pub fn saturated_flux(law: FluxLaw, u_star: f64, u_t: f64, d: f64, m: &Materials) -> f64 {
    let k = m.air_density_kg_m3 / GRAVITY;
    if !(u_star > 0.0) {
        return 0.0;
    }
    match law {
        FluxLaw::Bagnold => 1.8 * (d / BAGNOLD_D_REF).sqrt() * k * u_star.powi(3),
        FluxLaw::Kawamura => {
            if u_star <= u_t {
                0.0
            } else {
                2.78 * k * (u_star - u_t) * (u_star + u_t).powi(2)
            }
        }
        FluxLaw::Kok2012 => {
            let uit = impact_threshold(u_t);
            if u_star <= uit {
                0.0
            } else {
                5.0 * k * uit * (u_star * u_star - uit * uit)
            }
        }
    }
}

/// Mean wind speed of the neutral log profile, U(z) = (u*/κ) ln(z/z0); zero at and below z0.
/// Never negative and never NaN for finite inputs (z0 ≤ 0 is treated as "no wind").
pub fn log_wind(u_star: f64, z0: f64, z: f64) -> f64 {
    if !(z > z0) || !(z0 > 0.0) {
        return 0.0;
    }
    (u_star / KARMAN) * (z / z0).ln()
}

/// Bare-sand roughness length z0 = d/30 (Bagnold; grain roughness k_s/30 with k_s = d).
pub fn bare_sand_roughness(d: f64) -> f64 {
    d / 30.0
}

/// Drag coefficient of a sphere, Cheng (2009), valid for Re ≤ 2×10⁵.
pub fn cheng_drag_coefficient(re: f64) -> f64 {
    let re = re.max(1e-12);
    24.0 / re * (1.0 + 0.27 * re).powf(0.43) + 0.47 * (1.0 - (-0.04 * re.powf(0.38)).exp())
}

/// Terminal settling speed (m s⁻¹) of a sphere of diameter `d` with Cheng drag,
/// found by bisection on the force balance (3/4) C_D(Re) ρa w² / (ρs d) = g (1 − ρa/ρs).
pub fn settling_speed(d: f64, m: &Materials) -> f64 {
    // Plain g (no buoyancy term, ρa/ρs = 5×10⁻⁴) to match the flight kernels.
    let g_eff = GRAVITY;
    let drag_acc = |w: f64| {
        let re = w * d / m.air_kinematic_viscosity_m2_s;
        0.75 * cheng_drag_coefficient(re) * m.air_density_kg_m3 * w * w / (m.grain_density_kg_m3 * d)
    };
    let (mut lo, mut hi) = (0.0f64, 100.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if drag_acc(mid) < g_eff {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Response time (s) for the linear drag law: w_s / g (REFERENCE item 3), not the Stokes time.
pub fn default_response_time(d: f64, m: &Materials) -> f64 {
    settling_speed(d, m) / GRAVITY
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        ((a - b) / b).abs() <= rel
    }

    #[test]
    fn thresholds_match_reference_table() {
        let m = Materials::default();
        // REFERENCE item 1 table, ±1 %.
        for (d, bag, shao) in [(0.10e-3, 0.146, 0.237), (0.15e-3, 0.178, 0.243), (0.20e-3, 0.206, 0.259), (0.25e-3, 0.230, 0.278)] {
            let b = threshold_friction_velocity(ThresholdLaw::Bagnold, d, &m);
            let s = threshold_friction_velocity(ThresholdLaw::ShaoLu, d, &m);
            assert!(close(b, bag, 0.01), "Bagnold d={d}: {b} vs {bag}");
            assert!(close(s, shao, 0.01), "Shao-Lu d={d}: {s} vs {shao}");
        }
    }

    #[test]
    fn shao_lu_minimum_at_107_um() {
        let m = Materials::default();
        let mut best = (0.0, f64::MAX);
        for i in 1..2000 {
            let d = i as f64 * 0.1e-6;
            let u = threshold_friction_velocity(ThresholdLaw::ShaoLu, d, &m);
            if u < best.1 {
                best = (d, u);
            }
        }
        assert!((best.0 - 107e-6).abs() < 1.5e-6, "minimum at {} m", best.0);
        assert!(close(best.1, 0.236, 0.01), "minimum u*t {}", best.1);
    }

    #[test]
    fn flux_laws_match_reference_table() {
        let m = Materials::default();
        // d = 0.25 mm, u*ft = 0.230 (REFERENCE item 2 table), ±3 % (the table rounds u*t).
        let d = 0.25e-3;
        let ut = 0.230;
        let cases = [
            (FluxLaw::Bagnold, [0.0061, 0.0144, 0.0281]),
            (FluxLaw::Kawamura, [0.0068, 0.0234, 0.0499]),
            (FluxLaw::Kok2012, [0.0064, 0.0145, 0.0249]),
        ];
        for (law, q) in cases {
            for (u, want) in [0.3, 0.4, 0.5].iter().zip(q) {
                let got = saturated_flux(law, *u, ut, d, &m);
                assert!(close(got, want, 0.03), "{law:?} u*={u}: {got} vs {want}");
            }
        }
        // Scaling q(0.5)/q(0.3): Bagnold is pure cubic, 4.63.
        let r = saturated_flux(FluxLaw::Bagnold, 0.5, ut, d, &m) / saturated_flux(FluxLaw::Bagnold, 0.3, ut, d, &m);
        assert!(close(r, 4.63, 0.005), "{r}");
        let r = saturated_flux(FluxLaw::Kok2012, 0.5, ut, d, &m) / saturated_flux(FluxLaw::Kok2012, 0.3, ut, d, &m);
        assert!(close(r, 3.85, 0.01), "{r}");
    }

    #[test]
    fn cheng_drag_matches_table() {
        for (re, cd) in [(0.1, 242.8), (1.0, 26.6), (10.0, 4.26), (100.0, 1.10), (1000.0, 0.47)] {
            let got = cheng_drag_coefficient(re);
            assert!(close(got, cd, 0.02), "Re={re}: {got} vs {cd}");
        }
    }

    #[test]
    fn settling_speed_matches_table() {
        let m = Materials::default();
        for (d, ws) in [(0.15e-3, 1.00), (0.20e-3, 1.43), (0.25e-3, 1.84)] {
            let got = settling_speed(d, &m);
            assert!(close(got, ws, 0.02), "d={d}: {got} vs {ws}");
        }
    }

    #[test]
    fn log_wind_is_zero_below_z0_and_matches_table() {
        assert_eq!(log_wind(0.3, 5e-6, 5e-6), 0.0);
        assert_eq!(log_wind(0.3, 5e-6, 1e-7), 0.0);
        assert_eq!(log_wind(0.3, 5e-6, -1.0), 0.0);
        assert_eq!(log_wind(0.3, 0.0, 1.0), 0.0);
        assert_eq!(log_wind(0.3, 5e-6, f64::NAN), 0.0);
        // REFERENCE item 5: d = 0.15 mm, u* = 0.3: U(1 m) = 9.2, U(10 m) = 10.9.
        let z0 = bare_sand_roughness(0.15e-3);
        assert!(close(log_wind(0.3, z0, 1.0), 9.2, 0.005));
        assert!(close(log_wind(0.3, z0, 10.0), 10.9, 0.005));
        assert!(close(log_wind(0.5, bare_sand_roughness(0.25e-3), 10.0), 17.5, 0.005));
    }
}
