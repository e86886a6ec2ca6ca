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

/// Least-squares fit of q(x) = q_sat (1 − e^{−x/L}) (Sauermann et al. 2001's relaxation from
/// zero flux): for each trial L (geometric grid, 1 mm – 100 m, 0.5 % steps) q_sat is linear,
/// so the best pair is found exactly on the grid. Returns (q_sat, L, rms residual / q_sat).
pub fn fit_saturation(profile: &[(f64, f64)]) -> (f64, f64, f64) {
    let mut best = (0.0, 0.0, f64::INFINITY);
    let mut l = 1.0e-3;
    while l < 100.0 {
        let (mut fq, mut ff) = (0.0, 0.0);
        for &(x, q) in profile {
            let f = 1.0 - (-x / l).exp();
            fq += f * q;
            ff += f * f;
        }
        if ff > 0.0 {
            let qs = fq / ff;
            let res: f64 = profile.iter().map(|&(x, q)| (q - qs * (1.0 - (-x / l).exp())).powi(2)).sum();
            if res < best.2 {
                best = (qs, l, res);
            }
        }
        l *= 1.005;
    }
    let rms = (best.2 / profile.len().max(1) as f64).sqrt();
    (best.0, best.1, if best.0 > 0.0 { rms / best.0 } else { f64::INFINITY })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_a_known_saturation_length() {
        let profile: Vec<(f64, f64)> = (0..80).map(|i| {
            let x = 0.025 + i as f64 * 0.05;
            (x, 0.02 * (1.0 - (-x / 0.7).exp()) * (1.0 + 0.02 * ((i * 7919) % 13) as f64 / 13.0 - 0.01))
        }).collect();
        let (qs, l, rms) = fit_saturation(&profile);
        assert!((qs / 0.02 - 1.0).abs() < 0.02, "{qs}");
        assert!((l / 0.7 - 1.0).abs() < 0.05, "{l}");
        assert!(rms < 0.02);
    }
}
