//! The bed tiles: per 8 × 8-cell tile, the highest surface in it, so the landing test can skip
//! the march of a step that passes above every tile it could sample (ARCHITECTURE.md, "The
//! march's shortcut"). The shortcut returns what the march would return (no landing), so it
//! changes no result; it only saves the bilinear samples of grains flying high over the bed.
//!
//! The CPU backend takes exact maxima at the start of each `advance` (the bed is read-only
//! there); the GPU keeps an upper bound that every raising pass lifts with `atomicMax`
//! (`bed_tile_max` in `sand.wgsl`), starting from [`bounds`]. A bound above the true maximum
//! only makes the shortcut rarer, never wrong.

use crate::kernel::KernelParams;
use crate::kernel::V3;
use crate::passes::edge_index;
use crate::SandBed;
use std::sync::atomic::AtomicBool;

/// Whether the landing test may skip the march of a step that passes above the bounds of the
/// bed tiles it crosses. It changes no result, so it is always on; the tests
/// `march_shortcut_changes_nothing` (CPU and GPU) turn it off to check exactly that. The GPU
/// reads it when a field's pipelines are built, the CPU at every `advance`.
pub static MARCH_SHORTCUT: AtomicBool = AtomicBool::new(true);

/// Cells per side of a bed tile (`BED_TILE_SHIFT` in the shader).
pub const BED_TILE: u32 = 8;

/// Margin of the comparison, relative to the heights compared: the bilinear samples and the
/// step's interpolated heights are f32 (`PATH_ABOVE_MARGIN` in the shader).
pub const PATH_ABOVE_MARGIN: f32 = 1.0e-6;

/// The bed tiles of a `width` × `height` grid, or None where the sides are not whole tiles
/// (a periodic wrap of cells must be a wrap of tiles; the shortcut is off there).
pub fn tile_count(width: u32, height: u32) -> Option<u32> {
    (width % BED_TILE == 0 && height % BED_TILE == 0).then(|| (width / BED_TILE) * (height / BED_TILE))
}

/// Each tile's highest surface (bedrock + sand, quanta, at least 0; row-major tiles). One zero
/// word where the grid has no whole tiles (the GPU buffer is never empty).
pub fn bounds(bed: &SandBed) -> Vec<u32> {
    let (width, height) = (bed.width, bed.height);
    let Some(n) = tile_count(width, height) else { return vec![0] };
    let (w, tile) = (width as usize, BED_TILE as usize);
    let ntx = w / tile;
    let mut out = vec![0u32; n as usize];
    // Row by row, a tile's 8 cells at a time (the CPU takes this every step: it vectorises).
    for y in 0..height as usize {
        let tiles = &mut out[(y / tile) * ntx..][..ntx];
        let (rock, sand) = (&bed.bedrock_q[y * w..][..w], &bed.sand_q[y * w..][..w]);
        for ((top, r), s) in tiles.iter_mut().zip(rock.chunks_exact(tile)).zip(sand.chunks_exact(tile)) {
            let m = r.iter().zip(s).map(|(a, b)| a + b).fold(0, i32::max);
            *top = (*top).max(m as u32);
        }
    }
    out
}

/// A bed's tile maxima for one pass over the grains (the CPU twin of `bed_tile_max`).
#[derive(Clone, Debug)]
pub struct BedTiles {
    /// Tiles along x and y (0: the grid has no whole tiles, the shortcut is off).
    ntx: i32,
    nty: i32,
    max_q: Vec<u32>,
}

impl BedTiles {
    /// The exact maxima of `bed` now, or no tiles (every step marches) where `shortcut` is off.
    pub fn of(bed: &SandBed, shortcut: bool) -> Self {
        match tile_count(bed.width, bed.height).filter(|_| shortcut) {
            Some(_) => BedTiles { ntx: (bed.width / BED_TILE) as i32, nty: (bed.height / BED_TILE) as i32, max_q: bounds(bed) },
            None => BedTiles::none(),
        }
    }

    /// No tiles: the landing test always marches.
    pub fn none() -> Self {
        BedTiles { ntx: 0, nty: 0, max_q: Vec::new() }
    }

    /// True if the straight step p0 → p1 stays above every cell the march would sample (the
    /// bilinear surface at p0, at each sample and at p1 is a convex combination of the cells
    /// in the step's box, one cell wider each side), with a margin for f32 rounding; then the
    /// march would return no landing, so skipping it changes nothing. False where the box
    /// spans more than 3 × 3 tiles or a side has one tile (the march runs). The WGSL twin is
    /// `path_above_bed`.
    #[inline]
    pub fn path_above(&self, k: &KernelParams, p0: V3, p1: V3) -> bool {
        // A folded grain's box spans tiles -1 ..= n (one cell beyond each edge); n ≥ 2 as in
        // the shader, whose edge_index wraps only one period either side.
        if self.ntx < 2 || self.nty < 2 {
            return false;
        }
        let shift = BED_TILE.trailing_zeros();
        let cx0 = crate::kernel::floor(p0[0].min(p1[0]) * k.inv_cell_size - 0.5) as i32;
        let cx1 = crate::kernel::floor(p0[0].max(p1[0]) * k.inv_cell_size - 0.5) as i32 + 1;
        let cy0 = crate::kernel::floor(p0[1].min(p1[1]) * k.inv_cell_size - 0.5) as i32;
        let cy1 = crate::kernel::floor(p0[1].max(p1[1]) * k.inv_cell_size - 0.5) as i32 + 1;
        let (tx0, tx1, ty0, ty1) = (cx0 >> shift, cx1 >> shift, cy0 >> shift, cy1 >> shift);
        if tx1 - tx0 > 2 || ty1 - ty0 > 2 {
            return false;
        }
        let mut top = 0u32;
        for ty in ty0..=ty1 {
            let row = edge_index(k, ty, self.nty) * self.ntx;
            for tx in tx0..=tx1 {
                top = top.max(self.max_q[(row + edge_index(k, tx, self.ntx)) as usize]);
            }
        }
        let zt = top as f32 * k.quantum_m;
        p0[2].min(p1[2]) - zt > PATH_ABOVE_MARGIN * (zt.abs() + p0[2].abs() + p1[2].abs()) + 1.0e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-by-row maxima equal the per-cell definition (negative surfaces count as 0).
    #[test]
    fn bounds_are_each_tiles_highest_surface() {
        let (w, h) = (24u32, 16u32);
        let mut bed = SandBed::uniform(w, h, 0);
        for i in 0..(w * h) as usize {
            bed.bedrock_q[i] = (crate::rng::hash4(5, i as u32, 0, 0) % 1000) as i32 - 700;
            bed.sand_q[i] = (crate::rng::hash4(6, i as u32, 0, 0) % 500) as i32;
        }
        let got = bounds(&bed);
        let mut want = vec![0u32; 6];
        for i in 0..(w * h) as usize {
            let (x, y) = (i % w as usize, i / w as usize);
            let t = (y / 8) * 3 + x / 8;
            want[t] = want[t].max((bed.bedrock_q[i] + bed.sand_q[i]).max(0) as u32);
        }
        assert_eq!(got, want);
        assert!(want.iter().any(|&v| v > 0) && want.iter().all(|&v| v < 800));
        assert_eq!(bounds(&SandBed::uniform(20, 16, 5)), vec![0], "no whole tiles: one zero word");
    }
}
