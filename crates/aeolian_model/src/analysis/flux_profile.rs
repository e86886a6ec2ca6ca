//! The saltation flux as a function of distance downwind (open edges: how the flux adapts
//! after the upwind edge), and the saturation length fitted to it (REFERENCE item 11).

use crate::kernel::KernelParams;
use crate::passes::{Particle, AIRBORNE};

/// Time-averaged flux per unit width in strips across the wind, sampled from the grains in
/// flight: q(s) = Σ m v_along / (strip area), averaged over the samples taken.
#[derive(Clone, Debug)]
pub struct FluxProfile {
    /// Strip width along the wind, m.
    pub strip_m: f64,
    /// Σ over samples of Σ v_along of the grains in each strip, m s⁻¹.
    sum_v: Vec<f64>,
    /// Field area in each strip (cells whose centres fall in it), m².
    area: Vec<f64>,
    samples: u64,
    /// Distance downwind of the first corner the wind reaches, for a point: x·w − min.
    origin: f64,
    dir: (f64, f64),
}

impl FluxProfile {
    /// Strips of `strip_m` along the wind of the field of `k`.
    pub fn new(k: &KernelParams, strip_m: f64) -> Self {
        let dir = (k.wind_dir_x as f64, k.wind_dir_y as f64);
        let (lx, ly) = (k.domain_x as f64, k.domain_y as f64);
        let along = |x: f64, y: f64| x * dir.0 + y * dir.1;
        let corners = [along(0.0, 0.0), along(lx, 0.0), along(0.0, ly), along(lx, ly)];
        let origin = corners.iter().cloned().fold(f64::INFINITY, f64::min);
        let length = corners.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - origin;
        let n = ((length / strip_m).ceil() as usize).max(1);
        let mut area = vec![0.0; n];
        let dx = k.cell_size as f64;
        for cy in 0..k.height {
            for cx in 0..k.width {
                let s = along((cx as f64 + 0.5) * dx, (cy as f64 + 0.5) * dx) - origin;
                area[((s / strip_m) as usize).min(n - 1)] += dx * dx;
            }
        }
        Self { strip_m, sum_v: vec![0.0; n], area, samples: 0, origin, dir }
    }

    /// Adds one sample of the grains in flight.
    pub fn sample(&mut self, particles: &[Particle]) {
        let n = self.sum_v.len();
        for g in particles.iter().filter(|g| g.flags == AIRBORNE) {
            let s = g.pos[0] as f64 * self.dir.0 + g.pos[1] as f64 * self.dir.1 - self.origin;
            if s >= 0.0 {
                self.sum_v[((s / self.strip_m) as usize).min(n - 1)] += g.vel[0] as f64 * self.dir.0 + g.vel[1] as f64 * self.dir.1;
            }
        }
        self.samples += 1;
    }

    /// (strip centre distance downwind m, flux kg m⁻¹ s⁻¹) for each strip with field area,
    /// for grains of `grain_mass_kg` each.
    pub fn flux(&self, grain_mass_kg: f64) -> Vec<(f64, f64)> {
        let n = self.samples.max(1) as f64;
        (0..self.sum_v.len())
            .filter(|&i| self.area[i] > 0.0)
            .map(|i| ((i as f64 + 0.5) * self.strip_m, grain_mass_kg * self.sum_v[i] / (n * self.area[i])))
            .collect()
    }
}

/// The fitted relaxation of a flux profile towards saturation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relaxation {
    /// Saturated flux, kg m⁻¹ s⁻¹.
    pub q_sat: f64,
    /// Flux at x = 0 (the inflow), kg m⁻¹ s⁻¹.
    pub q0: f64,
    /// Saturation length L, m.
    pub length_m: f64,
    /// rms residual / q_sat.
    pub rms: f64,
}

/// Least-squares fit of q(x) = q_sat − (q_sat − q0) e^{−x/L} (the continuum models' relaxation
/// ∂q/∂x = (q_sat − q)/L, Sauermann et al. 2001): for each trial L (geometric grid, 1 mm –
/// 100 m, 0.5 % steps) the model is linear in (q_sat, q_sat − q0), so the best triple is found
/// exactly on the grid.
pub fn fit_relaxation(profile: &[(f64, f64)]) -> Relaxation {
    let n = profile.len() as f64;
    let mut best = Relaxation { q_sat: 0.0, q0: 0.0, length_m: 0.0, rms: f64::INFINITY };
    let mut best_res = f64::INFINITY;
    let mut l = 1.0e-3;
    while l < 100.0 {
        // q = a + b e, e = e^{−x/L}: normal equations of the two-parameter linear fit.
        let (mut se, mut see, mut sq, mut sqe) = (0.0, 0.0, 0.0, 0.0);
        for &(x, q) in profile {
            let e = (-x / l).exp();
            se += e;
            see += e * e;
            sq += q;
            sqe += q * e;
        }
        let det = n * see - se * se;
        if det.abs() > 1e-12 {
            let b = (n * sqe - se * sq) / det;
            let a = (sq - b * se) / n;
            let res: f64 = profile.iter().map(|&(x, q)| (q - a - b * (-x / l).exp()).powi(2)).sum();
            if res < best_res {
                best_res = res;
                best = Relaxation { q_sat: a, q0: a + b, length_m: l, rms: 0.0 };
            }
        }
        l *= 1.005;
    }
    best.rms = if best.q_sat > 0.0 { (best_res / n.max(1.0)).sqrt() / best.q_sat } else { f64::INFINITY };
    best
}

/// The first strip centre at which the flux reaches `fraction` of `q_sat` (None: never).
pub fn fetch_to(profile: &[(f64, f64)], q_sat: f64, fraction: f64) -> Option<f64> {
    profile.iter().find(|p| p.1 >= fraction * q_sat).map(|p| p.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_a_known_saturation_length() {
        for q0 in [0.0, 0.01] {
            let profile: Vec<(f64, f64)> = (0..80)
                .map(|i| {
                    let x = 0.025 + i as f64 * 0.05;
                    (x, (0.02 - (0.02 - q0) * (-x / 0.7).exp()) * (1.0 + 0.02 * ((i * 7919) % 13) as f64 / 13.0 - 0.01))
                })
                .collect();
            let r = fit_relaxation(&profile);
            assert!((r.q_sat / 0.02 - 1.0).abs() < 0.02, "{r:?}");
            assert!((r.q0 - q0).abs() < 0.001, "{r:?}");
            assert!((r.length_m / 0.7 - 1.0).abs() < 0.08, "{r:?}");
            assert!(r.rms < 0.02);
            // 90 % of saturation where (0.02 − q0) e^{−x/0.7} = 0.002.
            let x90 = 0.7 * ((0.02 - q0) / 0.002f64).ln();
            assert!(fetch_to(&profile, 0.02, 0.9).is_some_and(|x| (x - x90).abs() < 0.1), "{x90}");
        }
    }
}
