//! Gameplay edits that move sand without creating or losing any — a crater, a footprint, a
//! vehicle track — and the CPU twin of the GPU `edit_take` / `edit_give` passes.
//!
//! An edit is a [`SandMove`]: source cells, each giving up to a wanted amount (never more
//! than the sand it holds), and destination cells with integer weights, which share exactly
//! what the sources gave (quotient × weight, the remainder one quantum at a time in list
//! order). A frame's moves are applied together: every source of every move gives first,
//! then every destination receives, so the result does not depend on thread order and the
//! GPU matches this twin bit for bit. Moves applied together must not share source cells
//! ([`moves_overlap`]); the plugin defers an overlapping one to the next frame.

use crate::bed::SandBed;
use crate::params::{Edges, SandParams};

/// Most moves applied together (one frame on the GPU): the group scratch words.
pub const MAX_MOVES_PER_BATCH: usize = 32;
/// Most total destination weight of one move (GPU packing).
pub const MAX_MOVE_WEIGHT: u32 = 1 << 22;

/// A conserving move of sand (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SandMove {
    /// (cell, quanta wanted ≥ 0), one entry per cell.
    pub sources: Vec<(u32, i32)>,
    /// (cell, weight ≥ 1); a cell may appear once.
    pub dests: Vec<(u32, u32)>,
}

impl SandMove {
    /// Total destination weight.
    pub fn weight(&self) -> u32 {
        self.dests.iter().map(|d| d.1).sum()
    }

    /// Nothing to move (no source, or nowhere to put it).
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty() || self.dests.is_empty()
    }
}

/// The grid an edit is laid on: cell size, quantum and edge rule of a field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EditGrid {
    pub width: u32,
    pub height: u32,
    pub cell_size_m: f64,
    pub quantum_m: f64,
    /// Cells beyond an open edge do not exist (an edit there is cut at the edge); on a
    /// periodic field it wraps.
    pub open_edges: bool,
}

impl EditGrid {
    /// The grid of a field with these settings.
    pub fn of(p: &SandParams) -> Self {
        Self { width: p.width, height: p.height, cell_size_m: p.cell_size_m, quantum_m: p.advanced.sand_quantum_m, open_edges: p.advanced.edges == Edges::Open }
    }

    /// Cells whose centres lie within `reach_m` of the box around `points`, with the centre
    /// position (unwrapped, field metres), each cell once.
    fn cells_near(&self, lo: (f64, f64), hi: (f64, f64), reach_m: f64, mut f: impl FnMut(u32, f64, f64)) {
        let ok = [lo.0, lo.1, hi.0, hi.1, reach_m].iter().all(|v| v.is_finite()) && self.cell_size_m > 0.0 && reach_m >= 0.0;
        if !ok {
            return;
        }
        let dx = self.cell_size_m;
        let (w, h) = (self.width as i64, self.height as i64);
        let i0 = ((lo.0 - reach_m) / dx - 0.5).floor() as i64;
        let i1 = ((hi.0 + reach_m) / dx - 0.5).ceil() as i64;
        let j0 = ((lo.1 - reach_m) / dx - 0.5).floor() as i64;
        let j1 = ((hi.1 + reach_m) / dx - 0.5).ceil() as i64;
        // A periodic field holds each cell once: at most one period in each direction.
        let (i1, j1) = (i1.min(i0 + w - 1), j1.min(j0 + h - 1));
        for j in j0..=j1 {
            for i in i0..=i1 {
                let inside = (0..w).contains(&i) && (0..h).contains(&j);
                if self.open_edges && !inside {
                    continue;
                }
                let cell = (j.rem_euclid(h) * w + i.rem_euclid(w)) as u32;
                f(cell, (i as f64 + 0.5) * dx, (j as f64 + 0.5) * dx);
            }
        }
    }

    fn quanta(&self, depth_m: f64) -> i32 {
        if self.quantum_m > 0.0 { (depth_m / self.quantum_m).round().clamp(0.0, i32::MAX as f64 / 4.0) as i32 } else { 0 }
    }
}

fn positive(vals: &[f64]) -> bool {
    vals.iter().all(|v| v.is_finite() && *v > 0.0)
}

/// A crater: a paraboloid bowl of `depth_m` at the centre and `radius_m` across dug out, its
/// sand thrown onto an ejecta blanket out to twice the radius whose thickness falls off as
/// (r/R)⁻³ (McGetchin, Settle & Head 1973). Non-finite or non-positive sizes move nothing.
pub fn crater(grid: &EditGrid, center_m: (f64, f64), radius_m: f64, depth_m: f64) -> SandMove {
    let mut m = SandMove::default();
    if !positive(&[radius_m, depth_m]) || !center_m.0.is_finite() || !center_m.1.is_finite() {
        return m;
    }
    grid.cells_near(center_m, center_m, 2.0 * radius_m, |cell, x, y| {
        let r = ((x - center_m.0).powi(2) + (y - center_m.1).powi(2)).sqrt();
        if r <= radius_m {
            let want = grid.quanta(depth_m * (1.0 - (r / radius_m).powi(2)));
            if want > 0 {
                m.sources.push((cell, want));
            }
        } else if r <= 2.0 * radius_m {
            m.dests.push((cell, ((8.0 * (radius_m / r).powi(3)).round() as u32).max(1)));
        }
    });
    finish(m)
}

/// A footprint: a flat press of `depth_m` over a disc of `radius_m`, the sand pushed aside
/// into a ring out to 1.5 radii.
pub fn footprint(grid: &EditGrid, center_m: (f64, f64), radius_m: f64, depth_m: f64) -> SandMove {
    track(grid, center_m, center_m, radius_m, depth_m)
}

/// A track: a footprint of half-width `half_width_m` swept from `from_m` to `to_m`, the sand
/// pushed into berms out to 1.5 half-widths either side.
pub fn track(grid: &EditGrid, from_m: (f64, f64), to_m: (f64, f64), half_width_m: f64, depth_m: f64) -> SandMove {
    let mut m = SandMove::default();
    if !positive(&[half_width_m, depth_m]) || ![from_m.0, from_m.1, to_m.0, to_m.1].iter().all(|v| v.is_finite()) {
        return m;
    }
    let want = grid.quanta(depth_m);
    let lo = (from_m.0.min(to_m.0), from_m.1.min(to_m.1));
    let hi = (from_m.0.max(to_m.0), from_m.1.max(to_m.1));
    let (sx, sy) = (to_m.0 - from_m.0, to_m.1 - from_m.1);
    let len2 = sx * sx + sy * sy;
    grid.cells_near(lo, hi, 1.5 * half_width_m, |cell, x, y| {
        let t = if len2 > 0.0 { (((x - from_m.0) * sx + (y - from_m.1) * sy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = ((x - from_m.0 - t * sx).powi(2) + (y - from_m.1 - t * sy).powi(2)).sqrt();
        if d <= half_width_m {
            if want > 0 {
                m.sources.push((cell, want));
            }
        } else if d <= 1.5 * half_width_m {
            m.dests.push((cell, 1));
        }
    });
    finish(m)
}

/// Sorted by cell, total wanted within u32 (the GPU's group total), weights within
/// [`MAX_MOVE_WEIGHT`].
fn finish(mut m: SandMove) -> SandMove {
    m.sources.sort_unstable();
    m.dests.sort_unstable();
    let total: u64 = m.sources.iter().map(|s| s.1 as u64).sum();
    if total > u32::MAX as u64 {
        let f = u32::MAX as f64 / total as f64;
        for s in &mut m.sources {
            s.1 = (s.1 as f64 * f).floor() as i32;
        }
    }
    let weight: u64 = m.dests.iter().map(|d| d.1 as u64).sum();
    if weight > MAX_MOVE_WEIGHT as u64 {
        for d in &mut m.dests {
            d.1 = 1;
        }
        m.dests.truncate(MAX_MOVE_WEIGHT as usize);
    }
    m
}

/// Whether two moves share a source cell, or one's source is the other's destination (they
/// cannot be applied together: see the module docs).
pub fn moves_overlap(a: &SandMove, b: &SandMove) -> bool {
    let cells = |m: &SandMove| -> std::collections::HashSet<u32> { m.sources.iter().map(|s| s.0).chain(m.dests.iter().map(|d| d.0)).collect() };
    let (ca, cb) = (cells(a), cells(b));
    a.sources.iter().any(|s| cb.contains(&s.0)) || b.sources.iter().any(|s| ca.contains(&s.0))
}

/// The quanta each destination of a move receives from `total` given: quotient × weight,
/// then the remainder one quantum per weight unit in list order (the GPU's rule).
pub fn shares(total: u32, dests: &[(u32, u32)]) -> Vec<u32> {
    let w: u32 = dests.iter().map(|d| d.1).sum();
    if w == 0 {
        return vec![0; dests.len()];
    }
    let (q, r) = (total / w, total % w);
    let mut cum = 0u32;
    dests
        .iter()
        .map(|&(_, wt)| {
            let extra = if r > cum { (r - cum).min(wt) } else { 0 };
            cum += wt;
            q * wt + extra
        })
        .collect()
}

/// Applies moves together as the GPU does (every source gives, then every destination
/// receives). Returns the quanta moved. Moves that overlap ([`moves_overlap`]) or are empty
/// must not be passed together; an empty one moves nothing.
pub fn apply_moves(bed: &mut SandBed, moves: &[SandMove]) -> u64 {
    let n = bed.cell_count();
    let mut given = vec![0u32; moves.len()];
    for (g, m) in moves.iter().enumerate() {
        if m.is_empty() {
            continue;
        }
        for &(c, want) in &m.sources {
            let i = c as usize;
            if i < n {
                let take = want.clamp(0, bed.sand_q[i]);
                bed.sand_q[i] -= take;
                given[g] += take as u32;
            }
        }
    }
    let mut moved = 0u64;
    for (g, m) in moves.iter().enumerate() {
        if m.is_empty() {
            continue;
        }
        for (&(c, _), s) in m.dests.iter().zip(shares(given[g], &m.dests)) {
            if (c as usize) < n {
                bed.sand_q[c as usize] += s as i32;
                moved += s as u64;
            }
        }
    }
    moved
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(open: bool) -> EditGrid {
        EditGrid { width: 40, height: 30, cell_size_m: 0.01, quantum_m: 1e-5, open_edges: open }
    }

    fn bed() -> SandBed {
        let mut b = SandBed::uniform(40, 30, 3000);
        for (i, s) in b.sand_q.iter_mut().enumerate() {
            *s += ((i * 7919) % 500) as i32;
        }
        b
    }

    /// Every edit conserves sand exactly, on sand and on bare rock, periodic and open, also
    /// when it reaches over the edge; a crater leaves a bowl and a raised rim.
    #[test]
    fn edits_conserve_sand_exactly() {
        for open in [false, true] {
            let g = grid(open);
            for (center, r, d) in [((0.2, 0.15), 0.05, 0.01), ((0.005, 0.29), 0.08, 0.02), ((0.1, 0.1), 0.3, 0.5), ((0.2, 0.15), 0.004, 0.01)] {
                for m in [crater(&g, center, r, d), footprint(&g, center, r, d), track(&g, center, (center.0 + 0.1, center.1 - 0.05), r, d)] {
                    for mut b in [bed(), SandBed::uniform(40, 30, 0)] {
                        let before = b.total_sand();
                        apply_moves(&mut b, std::slice::from_ref(&m));
                        assert_eq!(b.total_sand(), before, "open {open}, {center:?} r {r}");
                        assert!(b.sand_q.iter().all(|&s| s >= 0));
                    }
                }
            }
        }
        let g = grid(false);
        let mut b = bed();
        let before = b.clone();
        let m = crater(&g, (0.2, 0.15), 0.06, 0.02);
        let moved = apply_moves(&mut b, &[m]);
        assert!(moved > 0);
        let at = |b: &SandBed, i: usize, j: usize| b.sand_q[j * 40 + i];
        assert!(at(&b, 19, 14) < at(&before, 19, 14) - 1500, "bowl");
        assert!(at(&b, 19 + 8, 14) > at(&before, 19 + 8, 14), "rim");
    }

    /// Shares add up to the total exactly and follow the weights.
    #[test]
    fn shares_are_exact() {
        for total in [0u32, 1, 7, 1000, u32::MAX] {
            for dests in [vec![(0, 1)], vec![(0, 3), (1, 1), (2, 8)], (0..100).map(|c| (c, 1 + c % 5)).collect::<Vec<_>>()] {
                let s = shares(total, &dests);
                assert_eq!(s.iter().map(|&v| v as u64).sum::<u64>(), total as u64);
                let w: u32 = dests.iter().map(|d| d.1).sum();
                for (v, d) in s.iter().zip(&dests) {
                    assert!(*v as u64 >= (total / w) as u64 * d.1 as u64);
                }
            }
        }
    }

    /// Bad sizes move nothing; overlapping edits are detected.
    #[test]
    fn bad_edits_move_nothing_and_overlaps_are_found() {
        let g = grid(false);
        for (r, d) in [(f64::NAN, 0.01), (0.05, -1.0), (0.0, 0.01), (f64::INFINITY, 0.01)] {
            assert!(crater(&g, (0.1, 0.1), r, d).is_empty());
            assert!(track(&g, (0.1, 0.1), (0.2, 0.1), r, d).is_empty());
        }
        assert!(crater(&g, (f64::NAN, 0.1), 0.05, 0.01).is_empty());
        let a = footprint(&g, (0.1, 0.1), 0.03, 0.01);
        assert!(moves_overlap(&a, &footprint(&g, (0.12, 0.1), 0.03, 0.01)));
        assert!(!moves_overlap(&a, &footprint(&g, (0.3, 0.2), 0.03, 0.01)));
    }
}
