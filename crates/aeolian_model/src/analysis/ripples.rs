//! 2-D measures of a rippled bed (issue 12): the dominant wavelength from the radially binned
//! 2-D power spectrum, how much of the relief is cell-scale noise, how transverse and how
//! straight the crests are, crest defects, ripple index, asymmetry and migration.
//!
//! Every measure is taken relative to the wind direction, so a scene with any wind reads the
//! same. Definitions (from a height grid z with its mean removed, P(k) = |ẑ(k)|², φ the
//! angle of k to the wind):
//! - dominant k₀: the peak of the radial spectrum (power summed in rings of one mode's
//!   width), refined as the power-weighted mean |k| within a factor √2 of the peak; λ = 2π/k₀;
//! - band: |k| within [k₀/2, 2k₀]; grid noise: |k| > π/(2Δx) (wavelengths under 4 cells);
//! - anisotropy A = Σ_band P cos²φ / Σ_band P (1 for crests across the wind, ½ for no
//!   orientation); orientation of the crest normal ½·atan2(Σ P sin 2φ, Σ P cos 2φ);
//! - coherence: the band-passed field's structure tensor box-averaged over λ,
//!   trace-weighted mean of √((J₁₁ − J₂₂)² + 4J₁₂²)/(J₁₁ + J₂₂);
//! - defects: crest pixels (band-passed local maxima along the wind above ¼ rms) whose
//!   8-neighbour crossing number says the crest line ends (1) or branches (≥ 3), per λ²;
//! - ripple index λ/H, H the median over crest pixels of the crest's height above the lowest
//!   point within one λ upwind; skewness of the along-wind slope (negative: gentle stoss,
//!   steep lee), and the same of the field low-passed to |k| ≤ 2k₀ (the fundamental and the
//!   second harmonic that carries a ripple's asymmetry, without the cell-scale noise that
//!   dominates raw slopes); migration from the peak of the cross-correlation of two snapshots.

use super::fft::{fft2, signed_mode, C64};
use crate::bed::SandBed;
use std::f64::consts::PI;

/// A height grid in metres with its mean removed, periodic on both axes.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightGrid {
    pub width: usize,
    pub height: usize,
    pub cell_size_m: f64,
    pub z: Vec<f64>,
}

impl HeightGrid {
    /// The bed's surface (bedrock + sand), mean removed.
    pub fn from_bed(bed: &SandBed, cell_size_m: f64, quantum_m: f64) -> Self {
        let z: Vec<f64> = (0..bed.cell_count()).map(|i| bed.surface_q(i) as f64 * quantum_m).collect();
        Self::new(bed.width as usize, bed.height as usize, cell_size_m, z)
    }

    /// `z` row-major `width × height`, m; the mean is removed here.
    pub fn new(width: usize, height: usize, cell_size_m: f64, mut z: Vec<f64>) -> Self {
        assert_eq!(z.len(), width * height, "height grid size");
        let mean = z.iter().sum::<f64>() / z.len().max(1) as f64;
        z.iter_mut().for_each(|v| *v -= mean);
        Self { width, height, cell_size_m, z }
    }

    /// Bilinear sample at (x, y) in cell units (cell centres at integers), periodic.
    pub fn sample(&self, x: f64, y: f64) -> f64 {
        sample(&self.z, self.width, self.height, x, y)
    }
}

fn sample(z: &[f64], w: usize, h: usize, x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let x0 = (fx as i64).rem_euclid(w as i64) as usize;
    let y0 = (fy as i64).rem_euclid(h as i64) as usize;
    let (x1, y1) = ((x0 + 1) % w, (y0 + 1) % h);
    let a = z[y0 * w + x0] + tx * (z[y0 * w + x1] - z[y0 * w + x0]);
    let b = z[y1 * w + x0] + tx * (z[y1 * w + x1] - z[y1 * w + x0]);
    a + ty * (b - a)
}

/// The measures of one bed (see the module docs). Lengths in metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RippleMeasures {
    /// Dominant wavelength λ = 2π/k₀ (0 for a flat bed).
    pub wavelength_m: f64,
    /// rms relief.
    pub rms_m: f64,
    /// Fraction of the variance within the band [k₀/2, 2k₀].
    pub band_fraction: f64,
    /// Fraction of the variance at wavelengths under 4 cells.
    pub grid_noise_fraction: f64,
    /// Spectral anisotropy A in the band.
    pub anisotropy: f64,
    /// Angle of the crest normal (the dominant wavevector) to the wind, degrees in
    /// (−90, 90]: 0 for crests perpendicular to the wind.
    pub orientation_deg: f64,
    /// Orientation coherence C of the band-passed field.
    pub coherence: f64,
    pub crest_ends: u32,
    pub crest_junctions: u32,
    /// (ends + junctions) per λ² of bed.
    pub defects_per_lambda2: f64,
    /// Median crest height above the trough within one λ upwind.
    pub crest_height_m: f64,
    /// λ / crest height (0 without crests).
    pub ripple_index: f64,
    /// Skewness of the along-wind slope.
    pub slope_skewness: f64,
    /// The same of the field low-passed to 0 < |k| ≤ 2k₀: the ripples' own asymmetry (slopes
    /// weigh the spectrum by k², so on a bed with any cell-scale noise the raw skewness is
    /// the noise's).
    pub band_slope_skewness: f64,
}

/// Power spectrum |ẑ(k)|² of the grid (unnormalised), row-major like the grid.
fn power_and_transform(g: &HeightGrid) -> (Vec<f64>, Vec<C64>) {
    let mut f: Vec<C64> = g.z.iter().map(|&v| (v, 0.0)).collect();
    fft2(&mut f, g.width, g.height, false);
    (f.iter().map(|c| c.0 * c.0 + c.1 * c.1).collect(), f)
}

/// Wavevector (rad m⁻¹) of spectrum index `i`.
fn wavevector(g: &HeightGrid, i: usize) -> (f64, f64) {
    let (w, h) = (g.width, g.height);
    let kx = 2.0 * PI * signed_mode(i % w, w) as f64 / (w as f64 * g.cell_size_m);
    let ky = 2.0 * PI * signed_mode(i / w, h) as f64 / (h as f64 * g.cell_size_m);
    (kx, ky)
}

/// One ring of the radially binned spectrum: |k| within ±½ ring width of `k_rad_m`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpectrumRing {
    /// Ring centre, rad m⁻¹ (ring `b` is b × the patch's fundamental).
    pub k_rad_m: f64,
    /// Share of the grid's variance (mean removed) in the ring.
    pub power_fraction: f64,
    /// Share of the ring's power along `wind_dir_rad` (Σ P cos²φ / Σ P): 1 for crests across
    /// the wind, 0.5 for isotropic relief.
    pub along_fraction: f64,
}

/// Ring width (rad m⁻¹): the coarser of the two axes' fundamentals.
fn ring_width(g: &HeightGrid) -> f64 {
    (2.0 * PI / (g.width as f64 * g.cell_size_m)).max(2.0 * PI / (g.height as f64 * g.cell_size_m))
}

/// Per ring b (index b; ring 0 empty): (Σ P, Σ P cos²φ), φ the angle of k to the wind.
fn ring_powers(g: &HeightGrid, power: &[f64], wind_dir_rad: f64) -> Vec<(f64, f64)> {
    let dk = ring_width(g);
    let (wx, wy) = (wind_dir_rad.cos(), wind_dir_rad.sin());
    let mut rings: Vec<(f64, f64)> = Vec::new();
    for (i, &p) in power.iter().enumerate() {
        let (kx, ky) = wavevector(g, i);
        let k = (kx * kx + ky * ky).sqrt();
        let b = (k / dk).round() as usize;
        if b == 0 {
            continue;
        }
        if rings.len() <= b {
            rings.resize(b + 1, (0.0, 0.0));
        }
        let c = (kx * wx + ky * wy) / k;
        rings[b].0 += p;
        rings[b].1 += p * c * c;
    }
    rings
}

/// The radially binned spectrum of `g` (ring 0, the mean, left out): where its variance lies
/// in wavelength and how much of each ring is across the wind. Two peaks show a pattern
/// with two scales, between which the dominant λ of [`measure`] can jump.
pub fn ring_spectrum(g: &HeightGrid, wind_dir_rad: f64) -> Vec<SpectrumRing> {
    let (power, _) = power_and_transform(g);
    let total: f64 = power.iter().skip(1).sum();
    let dk = ring_width(g);
    ring_powers(g, &power, wind_dir_rad)
        .iter()
        .enumerate()
        .skip(1)
        .map(|(b, &(p, along))| SpectrumRing {
            k_rad_m: b as f64 * dk,
            power_fraction: if total > 0.0 { p / total } else { 0.0 },
            along_fraction: if p > 0.0 { along / p } else { 0.0 },
        })
        .collect()
}

/// Dominant |k| (rad m⁻¹; 0 for a flat grid) from the radial spectrum.
fn dominant_k(g: &HeightGrid, power: &[f64]) -> f64 {
    let dk = ring_width(g);
    let rings: Vec<f64> = ring_powers(g, power, 0.0).iter().map(|r| r.0).collect();
    let Some((peak, &pp)) = rings.iter().enumerate().skip(1).max_by(|a, b| a.1.total_cmp(b.1)) else { return 0.0 };
    if pp <= 0.0 {
        return 0.0;
    }
    let kp = peak as f64 * dk;
    let (mut sk, mut sp) = (0.0, 0.0);
    for (i, &p) in power.iter().enumerate() {
        let (kx, ky) = wavevector(g, i);
        let k = (kx * kx + ky * ky).sqrt();
        if k >= kp / 2f64.sqrt() && k <= kp * 2f64.sqrt() {
            sk += p * k;
            sp += p;
        }
    }
    if sp > 0.0 { sk / sp } else { kp }
}

/// All measures of `g` for wind blowing towards `wind_dir_rad` (from +x, counter-clockwise).
pub fn measure(g: &HeightGrid, wind_dir_rad: f64) -> RippleMeasures {
    let (w, h) = (g.width, g.height);
    let n = (w * h) as f64;
    let rms = (g.z.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    let mut m = RippleMeasures { rms_m: rms, ..Default::default() };
    if rms <= 0.0 {
        return m;
    }
    let (power, transform) = power_and_transform(g);
    let total: f64 = power.iter().skip(1).sum();
    let k0 = dominant_k(g, &power);
    if k0 <= 0.0 || total <= 0.0 {
        return m;
    }
    let (wx, wy) = (wind_dir_rad.cos(), wind_dir_rad.sin());
    let noise_k = PI / (2.0 * g.cell_size_m);
    let (mut band, mut noise, mut along, mut s2, mut c2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut band_mask = vec![false; w * h];
    for (i, &p) in power.iter().enumerate().skip(1) {
        let (kx, ky) = wavevector(g, i);
        let k = (kx * kx + ky * ky).sqrt();
        if k > noise_k {
            noise += p;
        }
        if k >= k0 / 2.0 && k <= 2.0 * k0 {
            band_mask[i] = true;
            band += p;
            let (c, s) = ((kx * wx + ky * wy) / k, (ky * wx - kx * wy) / k);
            along += p * c * c;
            c2 += p * (c * c - s * s);
            s2 += p * 2.0 * s * c;
        }
    }
    m.wavelength_m = 2.0 * PI / k0;
    m.band_fraction = band / total;
    m.grid_noise_fraction = noise / total;
    m.anisotropy = if band > 0.0 { along / band } else { 0.0 };
    let mut orient = 0.5 * s2.atan2(c2).to_degrees();
    if orient <= -90.0 {
        orient += 180.0;
    }
    m.orientation_deg = orient;

    // Band-passed field.
    let mut f: Vec<C64> = transform.iter().zip(&band_mask).map(|(&c, &b)| if b { c } else { (0.0, 0.0) }).collect();
    fft2(&mut f, w, h, true);
    let zb: Vec<f64> = f.iter().map(|c| c.0 / n).collect();
    let lambda_cells = m.wavelength_m / g.cell_size_m;
    m.coherence = coherence(&zb, w, h, lambda_cells);
    let crest = crest_pixels(&zb, w, h, wx, wy);
    let (ends, junctions) = crest_defects(&crest, w, h);
    m.crest_ends = ends;
    m.crest_junctions = junctions;
    let area = n * g.cell_size_m * g.cell_size_m;
    m.defects_per_lambda2 = (ends + junctions) as f64 * m.wavelength_m * m.wavelength_m / area;

    // Crest heights above the trough one λ upwind (raw field).
    let steps = lambda_cells.ceil().max(1.0) as usize;
    let mut heights: Vec<f64> = Vec::new();
    for (i, _) in crest.iter().enumerate().filter(|(_, &c)| c) {
        let (x, y) = ((i % w) as f64, (i / w) as f64);
        let top = g.z[i];
        let low = (1..=steps).map(|s| g.sample(x - wx * s as f64, y - wy * s as f64)).fold(f64::INFINITY, f64::min);
        heights.push(top - low);
    }
    if !heights.is_empty() {
        heights.sort_by(f64::total_cmp);
        m.crest_height_m = heights[heights.len() / 2];
        if m.crest_height_m > 0.0 {
            m.ripple_index = m.wavelength_m / m.crest_height_m;
        }
    }
    m.slope_skewness = slope_skewness(g, wx, wy);
    let mut f: Vec<C64> = transform
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let (kx, ky) = wavevector(g, i);
            if (kx * kx + ky * ky).sqrt() <= 2.0 * k0 { c } else { (0.0, 0.0) }
        })
        .collect();
    fft2(&mut f, w, h, true);
    let low = HeightGrid { z: f.iter().map(|c| c.0 / n).collect(), ..g.clone() };
    m.band_slope_skewness = slope_skewness(&low, wx, wy);
    m
}

/// Trace-weighted coherence of the structure tensor box-averaged over `lambda_cells`.
fn coherence(zb: &[f64], w: usize, h: usize, lambda_cells: f64) -> f64 {
    let at = |x: usize, y: usize| zb[y * w + x];
    let mut j = vec![[0.0f64; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let gx = 0.5 * (at((x + 1) % w, y) - at((x + w - 1) % w, y));
            let gy = 0.5 * (at(x, (y + 1) % h) - at(x, (y + h - 1) % h));
            j[y * w + x] = [gx * gx, gy * gy, gx * gy];
        }
    }
    let r = ((lambda_cells / 2.0).round() as usize).max(1);
    let j = box_average(&box_average_rows(&j, w, h, r), w, h, r);
    let (mut num, mut den) = (0.0, 0.0);
    for [a, b, c] in j {
        num += ((a - b) * (a - b) + 4.0 * c * c).sqrt();
        den += a + b;
    }
    if den > 0.0 { num / den } else { 0.0 }
}

/// Periodic running sum over x of half-width `r` (window 2r + 1, capped at the row length).
fn box_average_rows(v: &[[f64; 3]], w: usize, h: usize, r: usize) -> Vec<[f64; 3]> {
    let r = r.min((w - 1) / 2);
    let mut out = vec![[0.0; 3]; w * h];
    for y in 0..h {
        let row = &v[y * w..(y + 1) * w];
        let mut s = [0.0; 3];
        for d in 0..=2 * r {
            let e = row[(d + w - r) % w];
            (0..3).for_each(|c| s[c] += e[c]);
        }
        for x in 0..w {
            out[y * w + x] = s;
            let (add, sub) = (row[(x + r + 1) % w], row[(x + w - r) % w]);
            (0..3).for_each(|c| s[c] += add[c] - sub[c]);
        }
    }
    out
}

/// The same over y.
fn box_average(v: &[[f64; 3]], w: usize, h: usize, r: usize) -> Vec<[f64; 3]> {
    let mut t = vec![[0.0; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            t[x * h + y] = v[y * w + x];
        }
    }
    let t = box_average_rows(&t, h, w, r);
    let mut out = vec![[0.0; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = t[x * h + y];
        }
    }
    out
}

/// Crest pixels: local maxima of the band-passed field along the wind, above ¼ of its rms.
fn crest_pixels(zb: &[f64], w: usize, h: usize, wx: f64, wy: f64) -> Vec<bool> {
    let rms = (zb.iter().map(|v| v * v).sum::<f64>() / zb.len() as f64).sqrt();
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let c = zb[i];
            c > 0.25 * rms && c > sample(zb, w, h, x - wx, y - wy) && c >= sample(zb, w, h, x + wx, y + wy)
        })
        .collect()
}

/// Crest line ends (crossing number 1, or 2 for an isolated pixel) and junctions
/// (8-connected clusters of pixels with crossing number ≥ 3).
fn crest_defects(crest: &[bool], w: usize, h: usize) -> (u32, u32) {
    const RING: [(i64, i64); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];
    let idx = |x: i64, y: i64| (y.rem_euclid(h as i64) as usize) * w + x.rem_euclid(w as i64) as usize;
    let mut ends = 0u32;
    let mut junction = vec![false; w * h];
    for i in (0..w * h).filter(|&i| crest[i]) {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        let ring: Vec<bool> = RING.iter().map(|(dx, dy)| crest[idx(x + dx, y + dy)]).collect();
        let cn = (0..8).filter(|&r| !ring[r] && ring[(r + 1) % 8]).count();
        match cn {
            0 if ring.iter().all(|&b| !b) => ends += 2,
            1 => ends += 1,
            c if c >= 3 => junction[i] = true,
            _ => {}
        }
    }
    // Count junction clusters, not pixels.
    let mut seen = vec![false; w * h];
    let mut junctions = 0u32;
    for s in 0..w * h {
        if !junction[s] || seen[s] {
            continue;
        }
        junctions += 1;
        let mut stack = vec![s];
        seen[s] = true;
        while let Some(i) = stack.pop() {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for (dx, dy) in RING {
                let j = idx(x + dx, y + dy);
                if junction[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    (ends, junctions)
}

/// Skewness of the along-wind slope (bilinear half-cell differences).
fn slope_skewness(g: &HeightGrid, wx: f64, wy: f64) -> f64 {
    let n = g.z.len() as f64;
    let s: Vec<f64> = (0..g.z.len())
        .map(|i| {
            let (x, y) = ((i % g.width) as f64, (i / g.width) as f64);
            g.sample(x + 0.5 * wx, y + 0.5 * wy) - g.sample(x - 0.5 * wx, y - 0.5 * wy)
        })
        .collect();
    let mean = s.iter().sum::<f64>() / n;
    let m2 = s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let m3 = s.iter().map(|v| (v - mean).powi(3)).sum::<f64>() / n;
    if m2 > 0.0 { m3 / m2.powf(1.5) } else { 0.0 }
}

/// Downwind displacement of `later` relative to `earlier`, m: the peak of their periodic
/// cross-correlation within half a wavelength (`lambda_m`) of zero, refined to a fraction of
/// a cell by a parabola through the peak along each axis.
pub fn migration_m(earlier: &HeightGrid, later: &HeightGrid, wind_dir_rad: f64, lambda_m: f64) -> f64 {
    let (w, h) = (earlier.width, earlier.height);
    assert_eq!((w, h), (later.width, later.height), "snapshots of one grid");
    let n = (w * h) as f64;
    let mut a: Vec<C64> = earlier.z.iter().map(|&v| (v, 0.0)).collect();
    let mut b: Vec<C64> = later.z.iter().map(|&v| (v, 0.0)).collect();
    fft2(&mut a, w, h, false);
    fft2(&mut b, w, h, false);
    // corr(s) = Σ_x a(x) b(x + s): transform b · conj(a).
    let mut c: Vec<C64> = a.iter().zip(&b).map(|(p, q)| (q.0 * p.0 + q.1 * p.1, q.1 * p.0 - q.0 * p.1)).collect();
    fft2(&mut c, w, h, true);
    let corr: Vec<f64> = c.iter().map(|v| v.0 / n).collect();
    let reach = (0.5 * lambda_m / earlier.cell_size_m).max(1.0);
    let (mut best, mut best_v) = (0usize, f64::NEG_INFINITY);
    for (i, &v) in corr.iter().enumerate() {
        let (sx, sy) = (signed_mode(i % w, w) as f64, signed_mode(i / w, h) as f64);
        if sx.abs() <= reach && sy.abs() <= reach && v > best_v {
            best = i;
            best_v = v;
        }
    }
    let (bx, by) = (best % w, best / w);
    let at = |x: usize, y: usize| corr[(y % h) * w + x % w];
    let parabola = |m: f64, c0: f64, p: f64| {
        let d = m - 2.0 * c0 + p;
        if d < 0.0 { 0.5 * (m - p) / d } else { 0.0 }
    };
    let fx = parabola(at(bx + w - 1, by), best_v, at(bx + 1, by));
    let fy = parabola(at(bx, by + h - 1), best_v, at(bx, by + 1));
    let sx = signed_mode(bx, w) as f64 + fx;
    let sy = signed_mode(by, h) as f64 + fy;
    (sx * wind_dir_rad.cos() + sy * wind_dir_rad.sin()) * earlier.cell_size_m
}

/// The sand a migrating ripple field carries as creep, kg m⁻¹ s⁻¹: a triangular ripple of
/// crest height `h` moving at `c` moves ½ (1 − p) ρs H c (the geometric estimate beside
/// Sherman et al. 2019, who found ripple creep 3.6 %, s.d. 2.3 %, of the total transport for
/// 1 ≤ u*/u*t ≤ 2.5; REFERENCE item 9). `bulk_density` is (1 − p) ρs.
pub fn ripple_creep_flux_kg_m_s(bulk_density: f64, crest_height_m: f64, migration_m_s: f64) -> f64 {
    0.5 * bulk_density * crest_height_m * migration_m_s
}

/// Snapshots this far apart track a ripple field's migration (`migration_tracked_m`): the
/// shift between two is read within ±λ/2, so it is unambiguous while the ripples move less
/// than that in between — up to 12 cm/min for λ = 1 cm, far above the 0.2–5 cm/min of impact
/// ripples (Sharp 1963; Andreotti et al. 2006). Two snapshots a wavelength's travel apart
/// (e.g. 200 s at 0.7 cm/min and λ = 2.4 cm) would read the same bed and a shift near 0.
pub const MIGRATION_TRACK_S: f64 = 5.0;

/// Downwind displacement over a series of snapshots (oldest first), m: the sum of the shifts
/// between consecutive ones ([`migration_m`], each within ±λ/2), so the total may exceed a
/// wavelength without aliasing.
pub fn migration_tracked_m(snapshots: &[HeightGrid], wind_dir_rad: f64, lambda_m: f64) -> f64 {
    snapshots.windows(2).map(|s| migration_m(&s[0], &s[1], wind_dir_rad, lambda_m)).sum()
}

/// Times of the tracking snapshots between `t0` and `t1` (s): t0, then every
/// [`MIGRATION_TRACK_S`] (the last gap shorter if needed), ending at t1.
pub fn migration_track_times(t0: f64, t1: f64) -> Vec<f64> {
    let n = ((t1 - t0) / MIGRATION_TRACK_S).ceil().max(1.0) as usize;
    (0..=n).map(|i| if i == n { t1 } else { t0 + i as f64 * MIGRATION_TRACK_S }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic uniform in [0, 1) for the synthetic fields.
    fn u(i: u64) -> f64 {
        crate::rng::unit_open0(crate::rng::hash4(i as u32, (i >> 32) as u32, 77, 5)) as f64
    }

    fn grid(w: usize, h: usize, f: impl Fn(f64, f64) -> f64) -> HeightGrid {
        HeightGrid::new(w, h, 0.005, (0..w * h).map(|i| f((i % w) as f64, (i / w) as f64)).collect())
    }

    #[test]
    fn a_straight_sine_is_transverse_coherent_and_defect_free() {
        let g = grid(128, 64, |x, _| 1e-3 * (2.0 * PI * x / 16.0).sin());
        let m = measure(&g, 0.0);
        assert!((m.wavelength_m - 16.0 * 0.005).abs() < 1e-9, "{m:?}");
        assert!(m.anisotropy > 0.999 && m.coherence > 0.99, "{m:?}");
        assert_eq!((m.crest_ends, m.crest_junctions), (0, 0), "{m:?}");
        assert!(m.grid_noise_fraction < 1e-12 && m.orientation_deg.abs() < 1e-6, "{m:?}");
        // Height crest-to-trough 2 mm: index 80 mm / 2 mm.
        assert!((m.ripple_index - 40.0).abs() < 1.0, "{m:?}");
        // Wind across the crests' normal: not ripples for this wind.
        let m = measure(&g, PI / 2.0);
        assert!(m.anisotropy < 1e-6 && (m.orientation_deg.abs() - 90.0).abs() < 1e-6, "{m:?}");
    }

    #[test]
    fn the_ring_spectrum_splits_two_scales_and_their_orientation() {
        // 128 × 128 cells: crests across the wind at λ = 16 cells (ring 8) carrying 4× the
        // variance of crests along the wind at λ = 32 cells (ring 4).
        let g = grid(128, 128, |x, y| 2e-3 * (2.0 * PI * x / 16.0).sin() + 1e-3 * (2.0 * PI * y / 32.0).sin());
        let rings = ring_spectrum(&g, 0.0);
        let at = |b: usize| rings[b - 1];
        assert!((at(8).k_rad_m - 2.0 * PI / (16.0 * 0.005)).abs() < 1e-9, "{:?}", at(8));
        assert!((at(8).power_fraction - 0.8).abs() < 1e-9 && (at(8).along_fraction - 1.0).abs() < 1e-9, "{:?}", at(8));
        assert!((at(4).power_fraction - 0.2).abs() < 1e-9 && at(4).along_fraction.abs() < 1e-9, "{:?}", at(4));
        assert!((rings.iter().map(|r| r.power_fraction).sum::<f64>() - 1.0).abs() < 1e-9);
        // The dominant λ is the stronger ring's; with the wind along +y the orientations swap.
        assert!((measure(&g, 0.0).wavelength_m - 16.0 * 0.005).abs() < 1e-9);
        assert!((ring_spectrum(&g, PI / 2.0)[3].along_fraction - 1.0).abs() < 1e-9);
    }
    #[test]
    fn oblique_wind_reads_like_wind_along_x() {
        // Wavevector (8, 4) modes on 128×64: angle atan2(4/64, 8/128) = 45°.
        let g = grid(128, 64, |x, y| 1e-3 * (2.0 * PI * (8.0 * x / 128.0 + 4.0 * y / 64.0)).sin());
        let m = measure(&g, 45f64.to_radians());
        assert!(m.anisotropy > 0.999 && m.coherence > 0.95 && m.orientation_deg.abs() < 1e-6, "{m:?}");
        assert_eq!(m.crest_ends + m.crest_junctions, 0, "{m:?}");
    }

    #[test]
    fn a_fifteen_degree_orientation_spread_stays_anisotropic() {
        let (w, h) = (256usize, 256usize);
        let waves: Vec<(f64, f64, f64)> = (0..24)
            .map(|i| {
                let ang = (-15.0 + 30.0 * u(i)).to_radians();
                let k = 2.0 * PI / 20.0;
                // Nearest lattice wavevector keeps the field periodic.
                let mx = (k * ang.cos() * w as f64 / (2.0 * PI)).round();
                let my = (k * ang.sin() * h as f64 / (2.0 * PI)).round();
                (mx, my, 2.0 * PI * u(i + 100))
            })
            .collect();
        let g = grid(w, h, |x, y| waves.iter().map(|&(mx, my, ph)| (2.0 * PI * (mx * x / w as f64 + my * y / h as f64) + ph).sin()).sum::<f64>() * 1e-4);
        let m = measure(&g, 0.0);
        assert!(m.anisotropy >= 0.95, "{m:?}");
        assert!(m.orientation_deg.abs() < 10.0, "{m:?}");
    }

    #[test]
    fn isotropic_noise_fails_the_ripple_targets() {
        let (w, h) = (128usize, 128usize);
        // Random phases on every mode of an annulus around λ = 12 cells.
        let mut f = vec![(0.0, 0.0); w * h];
        for (i, v) in f.iter_mut().enumerate() {
            let (mx, my) = (signed_mode(i % w, w) as f64, signed_mode(i / w, h) as f64);
            let k = (mx * mx + my * my).sqrt();
            if (k - w as f64 / 12.0).abs() < 3.0 {
                let ph = 2.0 * PI * u(i as u64);
                *v = (ph.cos(), ph.sin());
            }
        }
        fft2(&mut f, w, h, true);
        let g = HeightGrid::new(w, h, 0.005, f.iter().map(|c| c.0 * 1e-4).collect());
        let m = measure(&g, 0.0);
        assert!((m.anisotropy - 0.5).abs() < 0.06, "{m:?}");
        assert!(m.coherence < 0.6, "{m:?}");
        assert!(m.defects_per_lambda2 > 0.5, "{m:?}");
        assert!((m.wavelength_m / 0.005 - 12.0).abs() < 2.0, "{m:?}");
    }

    #[test]
    fn cell_scale_noise_is_counted_as_grid_noise() {
        let g = grid(64, 64, |x, y| 1e-3 * (2.0 * PI * x / 16.0).sin() + 1e-3 * if (x as i64 + y as i64) % 2 == 0 { 1.0 } else { -1.0 });
        let m = measure(&g, 0.0);
        assert!((m.grid_noise_fraction - 2.0 / 3.0).abs() < 0.01, "{m:?}");
    }

    #[test]
    fn a_sawtooth_with_a_steep_lee_has_negative_slope_skewness() {
        // Rises over 3/4 of the wavelength, drops over the last quarter (wind +x).
        let saw = |x: f64| {
            let t = (x / 20.0).fract();
            if t < 0.75 { t / 0.75 } else { (1.0 - t) / 0.25 }
        };
        let g = grid(120, 32, |x, _| 1e-3 * saw(x));
        let m = measure(&g, 0.0);
        assert!(m.slope_skewness < -0.5, "{m:?}");
        assert!(measure(&g, PI).slope_skewness > 0.5);
        // Low-passed to its second harmonic the sawtooth keeps the sign.
        assert!(m.band_slope_skewness < -0.3, "{m:?}");
        assert!(measure(&g, PI).band_slope_skewness > 0.3);
    }

    #[test]
    fn cell_scale_noise_does_not_set_the_band_skewness() {
        // The steep-lee sawtooth of 20 cells under a 6-cell sawtooth the other way round
        // (a one-cell rise, a five-cell fall; shorter ones look symmetric to the slope's
        // central difference) of 0.8 its height: the raw slopes are the small one's, the
        // low-passed field the ripple's.
        let saw = |x: f64, l: f64, up: f64| {
            let t = (x / l).fract();
            if t < up { t / up } else { (1.0 - t) / (1.0 - up) }
        };
        let g = grid(120, 32, |x, _| 1e-3 * saw(x, 20.0, 0.75) + 0.8e-3 * saw(x, 6.0, 1.0 / 6.0));
        let m = measure(&g, 0.0);
        assert!((m.wavelength_m - 20.0 * g.cell_size_m).abs() < 1e-9, "{m:?}");
        assert!(m.slope_skewness > 0.3, "the raw slopes are the noise's: {m:?}");
        assert!(m.band_slope_skewness < -0.3, "{m:?}");
    }

    #[test]
    fn one_dislocation_pair_gives_a_few_defects_and_perfect_stripes_none() {
        let (w, h) = (128usize, 128usize);
        let (k, a, b) = (2.0 * PI / 16.0, (40.0, 64.0), (88.0, 64.0));
        // A +1 and a −1 phase singularity: periodic far from the pair.
        let g = grid(w, h, |x, y| (k * x + (y - a.1).atan2(x - a.0) - (y - b.1).atan2(x - b.0)).cos() * 1e-3);
        let m = measure(&g, 0.0);
        let defects = m.crest_ends + m.crest_junctions;
        assert!((2..=6).contains(&defects), "{m:?}");
        assert!(m.crest_ends >= 2, "{m:?}");
        let stripes = grid(w, h, |x, _| (k * x).cos() * 1e-3);
        let s = measure(&stripes, 0.0);
        assert_eq!(s.crest_ends + s.crest_junctions, 0, "{s:?}");
    }

    #[test]
    fn a_y_shaped_crest_map_has_three_ends_and_one_junction() {
        let (w, h) = (32usize, 32usize);
        let mut c = vec![false; w * h];
        for y in 4..16 {
            c[y * w + 16] = true; // stem
        }
        for d in 1..10 {
            c[(15 + d) * w + 16 - d] = true; // left branch
            c[(15 + d) * w + 16 + d] = true; // right branch
        }
        assert_eq!(crest_defects(&c, w, h), (3, 1));
    }

    #[test]
    fn migration_finds_a_sub_cell_shift() {
        let f = |s: f64| move |x: f64, y: f64| 1e-3 * (2.0 * PI * (x - s) / 32.0).sin() + 2e-4 * (2.0 * PI * (x - s) / 8.0 + y / 5.0).cos();
        let a = grid(128, 32, f(0.0));
        let b = grid(128, 32, f(3.3));
        let d = migration_m(&a, &b, 0.0, 32.0 * 0.005);
        assert!((d / 0.005 - 3.3).abs() < 0.15, "{}", d / 0.005);
        assert!((migration_m(&b, &a, 0.0, 0.16) / 0.005 + 3.3).abs() < 0.15);
    }

    /// A crest field that moves 0.3 λ between snapshots, 1.2 λ in all: tracked, the total is
    /// 1.2 λ; read from the first and last snapshot alone it aliases to 0.2 λ.
    #[test]
    fn tracked_migration_does_not_alias_past_a_wavelength() {
        let f = |s: f64| move |x: f64, y: f64| 1e-3 * (2.0 * PI * (x - s) / 32.0).sin() + 2e-4 * (2.0 * PI * (x - s) / 32.0 + y / 5.0).cos();
        let snaps: Vec<HeightGrid> = (0..5).map(|i| grid(128, 32, f(0.3 * 32.0 * i as f64))).collect();
        let lambda = 32.0 * 0.005;
        let tracked = migration_tracked_m(&snaps, 0.0, lambda) / lambda;
        assert!((tracked - 1.2).abs() < 0.01, "tracked {tracked} λ");
        let ends = migration_m(&snaps[0], &snaps[4], 0.0, lambda) / lambda;
        assert!((ends - 0.2).abs() < 0.01, "the endpoints alone alias: {ends} λ");
        assert_eq!(migration_track_times(100.0, 112.0), vec![100.0, 105.0, 110.0, 112.0]);
        assert_eq!(migration_track_times(100.0, 110.0), vec![100.0, 105.0, 110.0]);
    }
}
