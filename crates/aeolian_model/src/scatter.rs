//! Scattering plants: seeded Poisson-disk sampling (Bridson 2007) in a disc, so scattered
//! stems never overlap each other or the plants already there, with the density asked for
//! where it fits. Seeded `rand` generator (Xoshiro256++: the same points on every platform).

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

/// Points per d² asked of the Poisson-disk set before the cut: Bridson's sets fill ~0.7/d²
/// in the open and less near the disc's rim, so 0.5/d² leaves ~1.4× the count to cut from.
const PACKING: f64 = 0.5;

/// Up to `count` points in the disc of `radius_m` around `center_m`: no two closer than
/// `min_spacing_m` (the new stems' diameter), none closer than `min_spacing_m / 2 + r` to an
/// `existing` stem (x, y, r). A Poisson-disk set with the spacing of the density asked for
/// (never below `min_spacing_m`), shuffled and cut to `count`; fewer come back when they do
/// not fit. Bad sizes give none.
pub fn poisson_disk(center_m: (f64, f64), radius_m: f64, count: usize, min_spacing_m: f64, existing: &[(f64, f64, f64)], seed: u64) -> Vec<(f64, f64)> {
    let ok = [center_m.0, center_m.1, radius_m, min_spacing_m].iter().all(|v| v.is_finite()) && radius_m > 0.0 && min_spacing_m >= 0.0;
    if !ok || count == 0 {
        return Vec::new();
    }
    let area = std::f64::consts::PI * radius_m * radius_m;
    let d = (PACKING * area / count as f64).sqrt().max(min_spacing_m).max(radius_m * 1e-4);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let cell = d / std::f64::consts::SQRT_2;
    let n = ((2.0 * radius_m / cell).ceil() as usize + 1).min(4096);
    let mut grid: Vec<Option<usize>> = vec![None; n * n];
    let origin = (center_m.0 - radius_m, center_m.1 - radius_m);
    let slot = |p: (f64, f64)| -> Option<usize> {
        let (i, j) = (((p.0 - origin.0) / cell).floor(), ((p.1 - origin.1) / cell).floor());
        (i >= 0.0 && j >= 0.0 && (i as usize) < n && (j as usize) < n).then(|| j as usize * n + i as usize)
    };
    let clear_of_existing = |p: (f64, f64)| existing.iter().all(|&(x, y, r)| ((p.0 - x).powi(2) + (p.1 - y).powi(2)).sqrt() >= 0.5 * min_spacing_m + r);
    let inside = |p: (f64, f64)| (p.0 - center_m.0).powi(2) + (p.1 - center_m.1).powi(2) <= radius_m * radius_m;
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut active: Vec<usize> = Vec::new();
    let fits = |points: &[(f64, f64)], grid: &[Option<usize>], p: (f64, f64)| -> bool {
        let Some(s) = slot(p) else { return false };
        let (i, j) = ((s % n) as i64, (s / n) as i64);
        for dj in -2..=2 {
            for di in -2..=2 {
                let (a, b) = (i + di, j + dj);
                if a < 0 || b < 0 || a >= n as i64 || b >= n as i64 {
                    continue;
                }
                if let Some(k) = grid[b as usize * n + a as usize] {
                    let q = points[k];
                    if (q.0 - p.0).powi(2) + (q.1 - p.1).powi(2) < d * d {
                        return false;
                    }
                }
            }
        }
        true
    };
    // Seeds: a few tries for a first point clear of the existing stems.
    for _ in 0..64 {
        let (rr, th) = (radius_m * rng.random::<f64>().sqrt(), std::f64::consts::TAU * rng.random::<f64>());
        let p = (center_m.0 + rr * th.cos(), center_m.1 + rr * th.sin());
        if clear_of_existing(p) {
            grid[slot(p).unwrap_or(0)] = Some(0);
            points.push(p);
            active.push(0);
            break;
        }
    }
    // Bridson: k = 30 candidates in the annulus [d, 2d] around a random active point.
    while !active.is_empty() && points.len() < 200_000 {
        let a = rng.random_range(0..active.len());
        let base = points[active[a]];
        let mut found = false;
        for _ in 0..30 {
            let (rr, th) = (d * (1.0 + 3.0 * rng.random::<f64>()).sqrt(), std::f64::consts::TAU * rng.random::<f64>());
            let p = (base.0 + rr * th.cos(), base.1 + rr * th.sin());
            if inside(p) && clear_of_existing(p) && fits(&points, &grid, p) {
                if let Some(s) = slot(p) {
                    grid[s] = Some(points.len());
                    active.push(points.len());
                    points.push(p);
                    found = true;
                    break;
                }
            }
        }
        if !found {
            active.swap_remove(a);
        }
    }
    // Shuffled (Fisher–Yates) so the cut keeps the whole disc, not the region grown first.
    for i in (1..points.len()).rev() {
        let j = rng.random_range(0..=i);
        points.swap(i, j);
    }
    points.truncate(count);
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    fn min_gap(p: &[(f64, f64)]) -> f64 {
        let mut m = f64::INFINITY;
        for i in 0..p.len() {
            for j in 0..i {
                m = m.min(((p[i].0 - p[j].0).powi(2) + (p[i].1 - p[j].1).powi(2)).sqrt());
            }
        }
        m
    }

    /// Stems never overlap (each other or the plants already there), stay in the disc, the
    /// count asked for comes where it fits, fewer where it cannot, and a seed gives the
    /// same points.
    #[test]
    fn scattered_stems_never_overlap() {
        let existing = [(0.5, 0.5, 0.05)];
        for seed in [1u64, 2, 99] {
            let p = poisson_disk((0.5, 0.5), 0.4, 40, 0.03, &existing, seed);
            assert_eq!(p.len(), 40, "seed {seed}: 40 fit easily");
            assert!(min_gap(&p) >= 0.03, "seed {seed}: {}", min_gap(&p));
            assert!(p.iter().all(|q| ((q.0 - 0.5).powi(2) + (q.1 - 0.5).powi(2)).sqrt() <= 0.4 + 1e-12));
            assert!(p.iter().all(|q| ((q.0 - 0.5).powi(2) + (q.1 - 0.5).powi(2)).sqrt() >= 0.05 + 0.015));
            assert_eq!(p, poisson_disk((0.5, 0.5), 0.4, 40, 0.03, &existing, seed));
        }
        // 1000 stems of 5 cm in a 20 cm disc cannot fit: as many as do, none overlapping.
        let p = poisson_disk((0.0, 0.0), 0.2, 1000, 0.05, &[], 7);
        assert!(p.len() > 5 && p.len() < 60, "{}", p.len());
        assert!(min_gap(&p) >= 0.05);
        assert!(poisson_disk((0.0, 0.0), f64::NAN, 10, 0.01, &[], 1).is_empty());
        assert!(poisson_disk((0.0, 0.0), 0.1, 0, 0.01, &[], 1).is_empty());
    }
}
