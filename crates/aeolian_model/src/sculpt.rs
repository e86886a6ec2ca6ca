//! Sculpting the bed with a brush (the editor's raise / lower / smooth), and the CPU twin of
//! the GPU `sculpt` pass. Nothing is created or lost silently: raising adds sand and lowering
//! removes it, both counted exactly ([`SculptApplied`]); smoothing only moves sand between
//! neighbours, so its requested changes sum to zero.

use crate::bed::SandBed;
use crate::kernel::MAX_COLUMN_QUANTA;

/// What a brush stroke does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BrushMode {
    /// Adds sand: `amount_m` at the centre, falling off to zero at the radius.
    Raise,
    /// Removes sand (never below the bedrock): `amount_m` at the centre.
    Lower,
    /// Moves sand from higher to lower neighbours; `amount_m` is the strength in [0, 1].
    Smooth,
}

/// One brush application at a field point (metres from the corner of cell (0, 0)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Brush {
    pub mode: BrushMode,
    pub center_m: (f64, f64),
    pub radius_m: f64,
    pub amount_m: f64,
}

/// Sand a sculpt pass actually added and removed, quanta.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SculptApplied {
    pub added: u64,
    pub removed: u64,
}

/// Smooth falloff (1 − (r/R)²)², 1 at the centre, 0 at and beyond the radius.
fn falloff(r: f64, radius: f64) -> f64 {
    if radius <= 0.0 || r >= radius {
        return 0.0;
    }
    let t = 1.0 - (r / radius).powi(2);
    t * t
}

/// The requested per-cell changes of a stroke, quanta, one entry per touched cell (sorted by
/// cell). Periodic like the field. Non-finite or negative sizes request nothing.
pub fn brush_delta(bed: &SandBed, cell_size_m: f64, quantum_m: f64, brush: &Brush) -> Vec<(u32, i32)> {
    if brush.mode != BrushMode::Smooth {
        return raise_lower_delta(bed.width, bed.height, cell_size_m, quantum_m, brush);
    }
    let (w, h) = (bed.width as i64, bed.height as i64);
    let Some(weight) = brush_weights(bed.width, bed.height, cell_size_m, quantum_m, brush) else { return Vec::new() };
    let b = brush;
    // Flows across the +x and +y edge of every touched cell, from the higher surface to
    // the lower, a fraction of the difference, at most a quarter of the giver's sand.
    let strength = b.amount_m.min(1.0);
    let mut delta = std::collections::BTreeMap::<u32, i64>::new();
    let idx = |i: i64, j: i64| (j.rem_euclid(h) * w + i.rem_euclid(w)) as usize;
    for (&c, &f) in &weight {
        let (i, j) = ((c as i64) % w, (c as i64) / w);
        for (ni, nj) in [(i + 1, j), (i, j + 1)] {
            let (a, n) = (c as usize, idx(ni, nj));
            if a == n {
                continue;
            }
            let diff = bed.surface_q(a) as i64 - bed.surface_q(n) as i64;
            let (giver, taker) = if diff > 0 { (a, n) } else { (n, a) };
            let flow = ((diff.abs() as f64) * 0.25 * strength * f).floor() as i64;
            let flow = flow.min(bed.sand_q[giver] as i64 / 4);
            if flow > 0 {
                *delta.entry(giver as u32).or_default() -= flow;
                *delta.entry(taker as u32).or_default() += flow;
            }
        }
    }
    delta.into_iter().filter(|&(_, d)| d != 0).map(|(c, d)| (c, d as i32)).collect()
}

/// The requested changes of a raise or lower stroke on a `width` × `height` grid (no bed
/// needed: only smoothing reads the surface); nothing for a smooth brush.
pub fn raise_lower_delta(width: u32, height: u32, cell_size_m: f64, quantum_m: f64, brush: &Brush) -> Vec<(u32, i32)> {
    let b = brush;
    let Some(weight) = brush_weights(width, height, cell_size_m, quantum_m, brush) else { return Vec::new() };
    let sign = match b.mode {
        BrushMode::Raise => 1,
        BrushMode::Lower => -1,
        BrushMode::Smooth => return Vec::new(),
    };
    weight
        .into_iter()
        .map(|(c, f)| (c, sign * (b.amount_m * f / quantum_m).round().min(i32::MAX as f64 / 2.0) as i32))
        .filter(|&(_, d)| d != 0)
        .collect()
}

/// The cells a brush touches with their falloff weight, periodic; None for bad sizes.
fn brush_weights(width: u32, height: u32, cell_size_m: f64, quantum_m: f64, brush: &Brush) -> Option<std::collections::BTreeMap<u32, f64>> {
    let b = brush;
    let ok = [b.center_m.0, b.center_m.1, b.radius_m, b.amount_m].iter().all(|v| v.is_finite()) && b.radius_m > 0.0 && b.amount_m > 0.0 && cell_size_m > 0.0 && quantum_m > 0.0;
    if !ok {
        return None;
    }
    let (w, h) = (width as i64, height as i64);
    let reach = (b.radius_m / cell_size_m).ceil() as i64 + 1;
    let reach_x = reach.min(w / 2);
    let reach_y = reach.min(h / 2);
    let (cx, cy) = (b.center_m.0 / cell_size_m - 0.5, b.center_m.1 / cell_size_m - 0.5);
    let (ci, cj) = (cx.round() as i64, cy.round() as i64);
    let mut weight = std::collections::BTreeMap::new();
    for dj in -reach_y..=reach_y {
        for di in -reach_x..=reach_x {
            let (i, j) = (ci + di, cj + dj);
            let r = ((i as f64 - cx).powi(2) + (j as f64 - cy).powi(2)).sqrt() * cell_size_m;
            let f = falloff(r, b.radius_m);
            if f > 0.0 {
                let cell = (j.rem_euclid(h) * w + i.rem_euclid(w)) as u32;
                weight.insert(cell, f);
            }
        }
    }
    Some(weight)
}

/// Merges requested changes (several strokes in one frame) into one entry per cell.
pub fn merge_deltas(parts: &[(u32, i32)]) -> Vec<(u32, i32)> {
    let mut m = std::collections::BTreeMap::<u32, i64>::new();
    for &(c, d) in parts {
        *m.entry(c).or_default() += d as i64;
    }
    m.into_iter().filter(|&(_, d)| d != 0).map(|(c, d)| (c, d.clamp(i32::MIN as i64 + 1, i32::MAX as i64) as i32)).collect()
}

/// Applies requested changes (one entry per cell) as the GPU `sculpt` pass does: a positive
/// change adds up to the column limit, a negative one removes at most the sand present.
pub fn apply_sculpt(bed: &mut SandBed, delta: &[(u32, i32)]) -> SculptApplied {
    let mut out = SculptApplied::default();
    for &(c, d) in delta {
        let i = c as usize;
        if i >= bed.cell_count() {
            continue;
        }
        let s = bed.sand_q[i];
        if d > 0 {
            let room = (MAX_COLUMN_QUANTA - (bed.bedrock_q[i] as i64 + s as i64)).max(0);
            let add = (d as i64).min(room) as i32;
            bed.sand_q[i] += add;
            out.added += add as u64;
        } else if d < 0 {
            let take = d.unsigned_abs().min(s as u32) as i32;
            bed.sand_q[i] -= take;
            out.removed += take as u64;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bumpy() -> SandBed {
        let mut b = SandBed::uniform(40, 30, 1000);
        for (i, s) in b.sand_q.iter_mut().enumerate() {
            *s += ((i * 7919) % 500) as i32;
        }
        b
    }

    #[test]
    fn raise_and_lower_account_for_every_quantum() {
        let mut bed = bumpy();
        let before = bed.total_sand();
        let raise = brush_delta(&bed, 0.01, 1e-5, &Brush { mode: BrushMode::Raise, center_m: (0.2, 0.15), radius_m: 0.05, amount_m: 0.002 });
        let requested: i64 = raise.iter().map(|&(_, d)| d as i64).sum();
        let a = apply_sculpt(&mut bed, &raise);
        assert!(requested > 0);
        assert_eq!(a.added as i64, requested);
        assert_eq!(bed.total_sand(), before + a.added);
        // Lowering far more than there is stops at the bedrock and says what it took.
        let lower = brush_delta(&bed, 0.01, 1e-5, &Brush { mode: BrushMode::Lower, center_m: (0.0, 0.0), radius_m: 0.04, amount_m: 1.0 });
        let b = apply_sculpt(&mut bed, &lower);
        assert!(b.removed > 0 && bed.sand_q.iter().all(|&s| s >= 0));
        assert_eq!(bed.total_sand(), before + a.added - b.removed);
        assert_eq!(bed.sand_q[0], 0, "the centre cell is stripped to the bedrock");
    }

    #[test]
    fn smoothing_moves_sand_without_creating_any() {
        let mut bed = bumpy();
        let before = bed.total_sand();
        let rough = |b: &SandBed| b.sand_q.windows(2).map(|w| (w[0] - w[1]).abs() as i64).sum::<i64>();
        let r0 = rough(&bed);
        for _ in 0..5 {
            let d = brush_delta(&bed, 0.01, 1e-5, &Brush { mode: BrushMode::Smooth, center_m: (0.2, 0.15), radius_m: 0.3, amount_m: 1.0 });
            assert_eq!(d.iter().map(|&(_, x)| x as i64).sum::<i64>(), 0, "smoothing requests must sum to zero");
            let a = apply_sculpt(&mut bed, &d);
            assert_eq!(a.added, a.removed);
        }
        assert_eq!(bed.total_sand(), before);
        assert!(rough(&bed) < r0 / 2, "smoothing did not smooth: {} → {}", r0, rough(&bed));
    }

    #[test]
    fn bad_brushes_request_nothing() {
        let bed = bumpy();
        for b in [
            Brush { mode: BrushMode::Raise, center_m: (f64::NAN, 0.0), radius_m: 0.1, amount_m: 0.01 },
            Brush { mode: BrushMode::Raise, center_m: (0.1, 0.1), radius_m: -1.0, amount_m: 0.01 },
            Brush { mode: BrushMode::Lower, center_m: (0.1, 0.1), radius_m: 0.1, amount_m: f64::INFINITY },
        ] {
            assert!(brush_delta(&bed, 0.01, 1e-5, &b).is_empty());
        }
    }
}
