//! Measurements on a height field: the 2-D ripple measures ([`ripples`]), the older
//! row-averaged along-x spectrum (kept for the speed-vs-error report's λ column), rms relief,
//! and the difference between two beds; the flux profile downwind of an open edge and its
//! saturation length ([`flux_profile`]); the bed's growth rate and phase speed per Fourier
//! mode ([`dispersion`]).

pub mod dispersion;
pub mod fft;
pub mod flux_profile;
pub mod ripples;

pub use ripples::{measure, migration_m, ripple_creep_flux_kg_m_s, migration_track_times, migration_tracked_m, MIGRATION_TRACK_S, ring_spectrum, HeightGrid, RippleMeasures, SpectrumRing};

use crate::bed::SandBed;

/// Spectral summary of a bed along x (the wind axis of the ripple scenes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RippleSpectrum {
    /// Wavelength of the strongest along-x Fourier mode (rows averaged in power), m; 0 for a
    /// flat bed.
    pub wavelength_m: f64,
    /// Power-weighted mean wavelength over modes ≥ 2 (less sensitive to one peak), m.
    pub mean_wavelength_m: f64,
    /// rms of the surface about each row's mean, m.
    pub rms_m: f64,
    /// Ripple height estimated as 2√2 × rms (a sine's crest-to-trough height), m.
    pub height_m: f64,
}

impl RippleSpectrum {
    /// Ripple index λ/H (0 when flat).
    pub fn index(&self) -> f64 {
        if self.height_m > 0.0 { self.wavelength_m / self.height_m } else { 0.0 }
    }
}

/// Power spectrum of every row (direct DFT, O(W²) per row: grids here are ≤ 1024 wide),
/// averaged over rows; modes 1..W/2. Returns (mode, power) pairs.
pub fn row_power_spectrum(bed: &SandBed, quantum_m: f64) -> Vec<(usize, f64)> {
    let (w, h) = (bed.width as usize, bed.height as usize);
    let mut power = vec![0.0f64; w / 2 + 1];
    let (cos, sin): (Vec<f64>, Vec<f64>) =
        (0..w).map(|i| (2.0 * std::f64::consts::PI * i as f64 / w as f64).sin_cos()).map(|(s, c)| (c, s)).unzip();
    for y in 0..h {
        let row: Vec<f64> = (0..w).map(|x| bed.surface_q(y * w + x) as f64 * quantum_m).collect();
        let mean = row.iter().sum::<f64>() / w as f64;
        for (m, pw) in power.iter_mut().enumerate().skip(1) {
            let (mut re, mut im) = (0.0, 0.0);
            for (x, z) in row.iter().enumerate() {
                let j = (m * x) % w;
                re += (z - mean) * cos[j];
                im -= (z - mean) * sin[j];
            }
            *pw += (re * re + im * im) / h as f64;
        }
    }
    power.into_iter().enumerate().skip(1).collect()
}

/// Dominant along-x wavelength, power-weighted mean wavelength and relief of `bed`.
pub fn ripple_spectrum(bed: &SandBed, cell_size_m: f64, quantum_m: f64) -> RippleSpectrum {
    let (w, h) = (bed.width as usize, bed.height as usize);
    let length = w as f64 * cell_size_m;
    let spec = row_power_spectrum(bed, quantum_m);
    let (mut best, mut best_p) = (0usize, 0.0f64);
    let (mut sw, mut sp) = (0.0, 0.0);
    for &(m, p) in &spec {
        if p > best_p {
            best = m;
            best_p = p;
        }
        if m >= 2 {
            sw += p * length / m as f64;
            sp += p;
        }
    }
    let mut ss = 0.0;
    for y in 0..h {
        let row: Vec<f64> = (0..w).map(|x| bed.surface_q(y * w + x) as f64 * quantum_m).collect();
        let mean = row.iter().sum::<f64>() / w as f64;
        ss += row.iter().map(|z| (z - mean) * (z - mean)).sum::<f64>();
    }
    let rms = (ss / (w * h) as f64).sqrt();
    RippleSpectrum {
        wavelength_m: if best > 0 && best_p > 0.0 { length / best as f64 } else { 0.0 },
        mean_wavelength_m: if sp > 0.0 { sw / sp } else { 0.0 },
        rms_m: rms,
        height_m: 2.0 * std::f64::consts::SQRT_2 * rms,
    }
}

/// rms difference of two beds' surfaces after removing each one's mean, m; each bed has its
/// own quantum height (runs at different cell sizes keep the grain mass, not the quantum).
/// Beds of different size are compared by block-averaging the finer one onto the coarser
/// grid (integer ratio); None otherwise.
pub fn rms_difference(a: &SandBed, quantum_a_m: f64, b: &SandBed, quantum_b_m: f64) -> Option<f64> {
    let ((coarse, qc), (fine, qf)) = if a.width <= b.width { ((a, quantum_a_m), (b, quantum_b_m)) } else { ((b, quantum_b_m), (a, quantum_a_m)) };
    if fine.width % coarse.width != 0 || fine.height % coarse.height != 0 {
        return None;
    }
    let (rx, ry) = ((fine.width / coarse.width) as usize, (fine.height / coarse.height) as usize);
    let (cw, ch) = (coarse.width as usize, coarse.height as usize);
    let fw = fine.width as usize;
    let mut fa = vec![0.0f64; cw * ch];
    for (i, v) in fa.iter_mut().enumerate() {
        let (x, y) = (i % cw, i / cw);
        let mut s = 0.0;
        for dy in 0..ry {
            for dx in 0..rx {
                s += fine.surface_q((y * ry + dy) * fw + x * rx + dx) as f64;
            }
        }
        *v = s / (rx * ry) as f64 * qf;
    }
    let ca: Vec<f64> = (0..cw * ch).map(|i| coarse.surface_q(i) as f64 * qc).collect();
    let ma = fa.iter().sum::<f64>() / fa.len() as f64;
    let mb = ca.iter().sum::<f64>() / ca.len() as f64;
    let ss: f64 = fa.iter().zip(&ca).map(|(x, y)| ((x - ma) - (y - mb)).powi(2)).sum();
    Some((ss / fa.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_bed_gives_its_wavelength_and_height() {
        let (w, h) = (200u32, 4u32);
        let mut bed = SandBed::uniform(w, h, 0);
        for y in 0..h as usize {
            for x in 0..w as usize {
                // λ = 40 cells, amplitude 1000 quanta.
                bed.sand_q[y * w as usize + x] = 2000 + (1000.0 * (2.0 * std::f64::consts::PI * x as f64 / 40.0).sin()).round() as i32;
            }
        }
        let s = ripple_spectrum(&bed, 0.005, 1e-6);
        assert!((s.wavelength_m - 0.2).abs() < 1e-9, "{s:?}");
        assert!((s.height_m - 2.0e-3).abs() < 1e-5, "{s:?}");
        assert!((s.index() - 100.0).abs() < 1.0);
    }

    #[test]
    fn rms_difference_block_averages_and_converts_quanta() {
        // The same 1 mm step profile at 2× resolution and half the quantum height: identical.
        let mut coarse = SandBed::uniform(4, 2, 0);
        let mut fine = SandBed::uniform(8, 4, 0);
        for i in 0..8 {
            coarse.sand_q[i] = if i % 4 < 2 { 1000 } else { 2000 };
        }
        for i in 0..32 {
            fine.sand_q[i] = if i % 8 < 4 { 2000 } else { 4000 };
        }
        assert!(rms_difference(&coarse, 1e-6, &fine, 0.5e-6).unwrap() < 1e-12);
        // Offset by 1 mm everywhere: the means are removed, still identical; halved steps differ.
        let flat = SandBed::uniform(4, 2, 1500);
        let d = rms_difference(&coarse, 1e-6, &flat, 1e-6).unwrap();
        assert!((d - 0.5e-3).abs() < 1e-12, "{d}");
        assert!(rms_difference(&coarse, 1e-6, &SandBed::uniform(3, 2, 0), 1e-6).is_none());
    }
}
