//! The terrain mesh's level of detail, from the bed's geometric error seen by the cameras.
//!
//! The terrain shades every fragment from the field's own textures (prefiltered normals,
//! self-shadow, haze), so the mesh only has to put the surface at the right height. On a CPU
//! rasteriser its cost grows with the triangle count (lavapipe: ~7 µs per quad of the
//! terrain at 960 × 540, docs/benchmarks.md), while a rippled bed a few millimetres high
//! looks the same through 8 segments as through 64. So the terrain is cut into chunks
//! ([`chunk_layout`]), and each is drawn at the coarsest of a chain of grids — its share of
//! the finest mesh ([`terrain_segments`](super::terrain_segments): one vertex per cell corner
//! up to `max_mesh_segments`), halved per side down to one segment — whose **height error**,
//! the largest height difference from that finest mesh over its vertices (what the coarser
//! mesh changes in the drawn surface), projects to at most
//! [`SandRenderSettings::max_screen_error_px`] pixels at the nearest point of the chunk's
//! bounds from any active camera (the error taken as if seen face-on: an upper bound). This
//! is the screen-space-error rule of terrain renderers (Lindstrom et al. 1996, "Real-time,
//! continuous level of detail rendering of height fields"; Ulrich 2002, "Rendering massive
//! terrains using chunked level of detail control"). Where chunks of different levels meet,
//! [`super::terrain::terrain_mesh_chunked`] snaps the finer edge onto the coarser one's
//! vertices, so there are no cracks.
//!
//! The errors are measured on [`SandSurface`] (the CPU copy of the bed, read back every
//! `surface_readback_frames`) whenever it changes; sculpting makes them unknown (the copy is
//! behind the edit), and the finest mesh is drawn until two copies taken after the last edit
//! have arrived (asked for at once, not at the next periodic readback).

use super::{terrain_segments, SandRenderSettings, SandSurface, SandTerrain};
use crate::edits::{SandEdit, SandEditQueue};
use crate::plugin::{SandReadbackRequest, SandSculpt, SandStats, SandTextures};
use bevy::prelude::*;

/// Most chunks per side, and the fewest cells a chunk spans per side.
const MAX_CHUNKS: u32 = 8;
const MIN_CHUNK_CELLS: u32 = 32;

/// A rectangle of the terrain with its own level of detail.
#[derive(Clone, Debug, PartialEq)]
pub struct TerrainChunk {
    /// Cells it covers: x0, z0 (first) and x1, z1 (one past the last).
    pub cells: UVec4,
    /// Segments of its finest level: its share of the terrain's finest mesh.
    pub finest: UVec2,
    /// (segments, largest height error in field metres before the vertical scale), finest
    /// first; empty while unknown (then the finest level is drawn).
    pub errors: Vec<(UVec2, f32)>,
    /// Segments to draw: chosen for the current cameras, the finest while the errors are unknown.
    pub level: UVec2,
    /// Whether `level` was chosen from known errors (so changes from it are damped).
    chosen: bool,
}

impl TerrainChunk {
    /// Origin and size in field metres.
    pub fn rect_m(&self, cell_size_m: f32) -> (Vec2, Vec2) {
        let c = self.cells;
        (Vec2::new(c.x as f32, c.y as f32) * cell_size_m, Vec2::new((c.z - c.x) as f32, (c.w - c.y) as f32) * cell_size_m)
    }
}

/// The chunks of a terrain of `cells` whose finest mesh has `finest` segments per side: up to
/// [`MAX_CHUNKS`] per side of at least [`MIN_CHUNK_CELLS`] cells, each with its share of the
/// finest segments (rounded up); the chunks per side and the chunks, row-major.
pub fn chunk_layout(cells: UVec2, finest: UVec2) -> (UVec2, Vec<TerrainChunk>) {
    let count = |n: u32| (n / MIN_CHUNK_CELLS).clamp(1, MAX_CHUNKS);
    let (cx, cz) = (count(cells.x), count(cells.y));
    let mut out = Vec::with_capacity((cx * cz) as usize);
    for j in 0..cz {
        for i in 0..cx {
            let (x0, x1) = (i * cells.x / cx, (i + 1) * cells.x / cx);
            let (z0, z1) = (j * cells.y / cz, (j + 1) * cells.y / cz);
            let share = |f: u32, n: u32, total: u32| (f * n).div_ceil(total).clamp(1, n);
            let finest = UVec2::new(share(finest.x, x1 - x0, cells.x), share(finest.y, z1 - z0, cells.y));
            out.push(TerrainChunk { cells: UVec4::new(x0, z0, x1, z1), finest, errors: Vec::new(), level: finest, chosen: false });
        }
    }
    (UVec2::new(cx, cz), out)
}

/// The level of detail of a terrain's mesh (on the terrain entity): its chunks, their errors
/// and the levels drawn.
#[derive(Component, Clone, Debug, Default)]
pub struct SandTerrainLod {
    /// Chunks per side.
    pub grid: UVec2,
    /// The chunks, row-major.
    pub chunks: Vec<TerrainChunk>,
    /// The terrain's finest segments the layout was made for.
    pub(crate) finest: UVec2,
    /// Surface copies to skip before the errors are trusted again (after an edit).
    pub(crate) stale_copies: u32,
    /// The field's edit counters last seen (sculpted in, out, moved), to notice edits made
    /// by any path.
    pub(crate) edits_seen: (u64, u64, u64),
}

impl SandTerrainLod {
    /// The levels drawn, one per chunk.
    pub fn levels(&self) -> Vec<UVec2> {
        self.chunks.iter().map(|c| c.level).collect()
    }
}

/// Vertex heights of a `segments` grid over the field rectangle at `origin` of `size`
/// (metres): the bilinear surface at each vertex, as the terrain's vertex shader samples it
/// ([`SandSurface::height_at`]).
fn vertex_heights(surface: &SandSurface, origin: Vec2, size: Vec2, segments: UVec2) -> Vec<f32> {
    let (nx, nz) = (segments.x.max(1), segments.y.max(1));
    let mut v = Vec::with_capacity(((nx + 1) * (nz + 1)) as usize);
    for j in 0..=nz {
        for i in 0..=nx {
            let (x, z) = (origin.x + i as f32 / nx as f32 * size.x, origin.y + j as f32 / nz as f32 * size.y);
            v.push(surface.height_at(x, z).unwrap_or(0.0));
        }
    }
    v
}

/// Height of a `segments` mesh through `vertices` ([`vertex_heights`]) at (x, z) relative to
/// its rectangle's origin: [`super::terrain::terrain_mesh_chunked`]'s grid, each quad split
/// along its (i + 1, j) – (i, j + 1) diagonal.
fn mesh_height(vertices: &[f32], segments: UVec2, size: Vec2, x: f32, z: f32) -> f32 {
    let (nx, nz) = (segments.x.max(1), segments.y.max(1));
    let (fx, fz) = ((x / size.x * nx as f32).clamp(0.0, nx as f32), (z / size.y * nz as f32).clamp(0.0, nz as f32));
    let (qi, qj) = ((fx.floor() as u32).min(nx - 1), (fz.floor() as u32).min(nz - 1));
    let (u, v) = (fx - qi as f32, fz - qj as f32);
    let at = |i: u32, j: u32| vertices[(j * (nx + 1) + i) as usize];
    let (a, b, c, d) = (at(qi, qj), at(qi + 1, qj), at(qi, qj + 1), at(qi + 1, qj + 1));
    if u + v <= 1.0 { a + u * (b - a) + v * (c - a) } else { d + (1.0 - u) * (c - d) + (1.0 - v) * (b - d) }
}

/// The largest height difference between a `level` mesh and the `finest` one over the field
/// rectangle at `origin` of `size` (metres), over the finest mesh's vertices (where its own
/// triangles are exact), field metres: what drawing the coarser mesh changes. The finest mesh
/// is the reference — what is drawn without a level of detail (one vertex per cell corner, or
/// `max_mesh_segments`).
pub fn mesh_height_error(surface: &SandSurface, origin: Vec2, size: Vec2, finest: UVec2, level: UVec2) -> f32 {
    if surface.surface_m.is_empty() || level == finest {
        return 0.0;
    }
    let (fine, coarse) = (vertex_heights(surface, origin, size, finest), vertex_heights(surface, origin, size, level));
    let (nx, nz) = (finest.x.max(1), finest.y.max(1));
    let mut worst = 0.0f32;
    for j in 0..=nz {
        for i in 0..=nx {
            let (x, z) = (i as f32 / nx as f32 * size.x, j as f32 / nz as f32 * size.y);
            worst = worst.max((fine[(j * (nx + 1) + i) as usize] - mesh_height(&coarse, level, size, x, z)).abs());
        }
    }
    worst
}

/// The chain of levels from `finest` (halved per side, rounded up, down to one segment) with
/// each one's height error against the finest, over the rectangle at `origin` of `size`.
pub fn level_errors(surface: &SandSurface, origin: Vec2, size: Vec2, finest: UVec2) -> Vec<(UVec2, f32)> {
    let mut out = Vec::new();
    let mut s = finest.max(UVec2::ONE);
    loop {
        out.push((s, mesh_height_error(surface, origin, size, finest, s)));
        if s == UVec2::ONE {
            return out;
        }
        s = UVec2::new(s.x.div_ceil(2), s.y.div_ceil(2));
    }
}

/// Pixels per metre of a length seen face-on at the nearest point of a world box, for one
/// camera: the projection's focal scale over the depth (perspective) or over nothing
/// (orthographic). Infinite when the camera is inside the box.
pub fn pixels_per_metre(clip_from_view: Mat4, viewport_height_px: f32, camera_at: Vec3, box_min: Vec3, box_max: Vec3) -> f32 {
    let focal = clip_from_view.y_axis.y.abs() * 0.5 * viewport_height_px;
    let perspective = clip_from_view.w_axis.w.abs() < 0.5;
    if !perspective {
        return focal;
    }
    let nearest = camera_at.clamp(box_min, box_max);
    let d = camera_at.distance(nearest);
    if d <= 0.0 { f32::INFINITY } else { focal / d }
}

/// The coarsest level whose error, scaled by `metres_to_px`, is at most `tolerance_px`; once
/// a level is drawn (`current`), a coarser one only if it is within `0.7 × tolerance_px` (so a
/// camera hovering at a threshold does not rebuild the mesh every frame). Levels are finest
/// first.
pub fn choose_level(errors: &[(UVec2, f32)], metres_to_px: f32, tolerance_px: f32, current: Option<UVec2>) -> UVec2 {
    let Some(&(finest, _)) = errors.first() else { return current.unwrap_or(UVec2::ONE) };
    if !metres_to_px.is_finite() {
        return finest; // a camera inside the bounds: every error is too large
    }
    let current = current.unwrap_or(UVec2::ZERO);
    let current_px = errors.iter().find(|(s, _)| *s == current).map(|(_, e)| e * metres_to_px);
    let mut chosen = finest;
    for &(s, e) in errors {
        let px = e * metres_to_px;
        let coarser_than_current = s.x < current.x || s.y < current.y;
        let limit = if coarser_than_current && current_px.is_some_and(|c| c <= tolerance_px) { 0.7 * tolerance_px } else { tolerance_px };
        if px <= limit {
            chosen = s;
        } else {
            break;
        }
    }
    chosen
}

/// Measures each terrain chunk's level errors when its field's surface copy changes, and picks
/// each chunk's level for the active cameras every frame (before [`super::sync_meshes`]
/// builds the mesh).
#[allow(clippy::type_complexity)]
pub(crate) fn update_terrain_lod(
    settings: Res<SandRenderSettings>,
    mut fields: Query<(&SandTextures, Ref<SandSurface>, &SandSculpt, &SandEditQueue, &SandStats, &mut SandReadbackRequest)>,
    mut terrain: Query<(&SandTerrain, &mut SandTerrainLod, &GlobalTransform)>,
    cameras: Query<(&Camera, &GlobalTransform)>,
    mut edits: MessageReader<SandEdit>,
) {
    let edit_sent = edits.read().count() > 0;
    let views: Vec<(Mat4, f32, Vec3)> = cameras
        .iter()
        .filter(|(c, _)| c.is_active)
        .filter_map(|(c, g)| Some((c.clip_from_view(), c.physical_viewport_size()?.y as f32, g.translation())))
        .collect();
    for (t, mut lod, at) in &mut terrain {
        let Ok((textures, surface, sculpt, queue, stats, mut request)) = fields.get_mut(t.field) else { continue };
        let finest = terrain_segments(textures, &settings);
        let cells = UVec2::new(textures.width, textures.height);
        if lod.finest != finest || lod.chunks.is_empty() {
            lod.finest = finest;
            (lod.grid, lod.chunks) = chunk_layout(cells, finest);
        }
        // Edit counters only grow within a run (they restart at zero with the field).
        let counters = (stats.stats.sculpt_added, stats.stats.sculpt_removed, stats.stats.edit_moved);
        let seen = lod.edits_seen;
        let counted = counters.0 > seen.0 || counters.1 > seen.1 || counters.2 > seen.2;
        lod.edits_seen = counters;
        let ours = surface.generation == textures.generation && !surface.surface_m.is_empty();
        let cell = textures.cell_size_m;
        if edit_sent || counted || !sculpt.pending.is_empty() || !queue.pending.is_empty() {
            // The copy predates the edit (and so may the next one, requested before it).
            lod.chunks.iter_mut().for_each(|c| c.errors.clear());
            lod.stale_copies = 2;
        } else if surface.is_changed() && lod.stale_copies > 0 {
            lod.stale_copies -= 1;
        }
        if lod.stale_copies > 0 {
            // Fresh copies now rather than at the next periodic readback (30 frames: seconds
            // of the finest mesh on a CPU rasteriser after every stroke).
            if !request.heights {
                request.heights = true;
            }
        } else if ours && (surface.is_changed() || lod.chunks.iter().any(|c| c.errors.is_empty())) {
            for c in lod.chunks.iter_mut() {
                let (origin, size) = c.rect_m(cell);
                c.errors = level_errors(&surface, origin, size, c.finest);
            }
        }
        let tolerance = settings.max_screen_error_px;
        // World metres per field metre of height: the vertical scale and the transform's.
        let scale = settings.vertical_scale * at.affine().matrix3.y_axis.length();
        let vs = settings.vertical_scale;
        let (lo, hi) = (surface.min_m * vs, surface.max_m * vs);
        for c in lod.chunks.iter_mut() {
            if tolerance <= 0.0 || c.errors.is_empty() || views.is_empty() || !ours {
                c.level = c.finest;
                c.chosen = false;
                continue;
            }
            // The chunk's bounds in world space (the box of its transformed corners).
            let (o, sz) = c.rect_m(cell);
            let corners = (0..8).map(|k| at.transform_point(Vec3::new(if k & 1 == 0 { o.x } else { o.x + sz.x }, if k & 2 == 0 { lo } else { hi }, if k & 4 == 0 { o.y } else { o.y + sz.y })));
            let (bmin, bmax) = corners.fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| (a.min(p), b.max(p)));
            let px_per_m = views.iter().map(|&(clip, h, eye)| pixels_per_metre(clip, h, eye, bmin, bmax)).fold(0.0f32, f32::max);
            let drawn = c.chosen.then_some(c.level);
            c.level = choose_level(&c.errors, scale * px_per_m, tolerance, drawn);
            c.chosen = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn surface(w: u32, h: u32, cell: f32, z: impl Fn(f32, f32) -> f32) -> SandSurface {
        let surface_m: Vec<f32> = (0..w * h).map(|k| z(((k % w) as f32 + 0.5) * cell, ((k / w) as f32 + 0.5) * cell)).collect();
        let (min_m, max_m) = surface_m.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        SandSurface { generation: 1, step: 0, width: w, height: h, cell_size_m: cell, surface_m, min_m, max_m }
    }

    /// A flat bed has no error at any level and the finest none by definition; a smooth
    /// periodic hill's error grows about fourfold per doubling of the segment (second order)
    /// and is bounded by the relief; a one-cell spike is missed by the coarser levels by up to
    /// what the finest mesh shows of it (its corners average four cells: a quarter).
    #[test]
    fn height_error_is_the_distance_from_the_finest_mesh() {
        let flat = surface(64, 48, 0.01, |_, _| 0.2);
        for (_, e) in level_errors(&flat, Vec2::ZERO, flat.size_m(), UVec2::new(64, 48)) {
            assert!(e < 1e-6, "flat bed: error {e}");
        }
        let (l, a) = (0.64f32, 0.05f32);
        let hill = surface(64, 64, 0.01, |x, z| a * (std::f32::consts::TAU * x / l).sin() * (std::f32::consts::TAU * z / l).cos());
        let errs = level_errors(&hill, Vec2::ZERO, hill.size_m(), UVec2::splat(64));
        println!("hill: {errs:?}");
        assert_eq!(errs.iter().map(|(s, _)| s.x).collect::<Vec<_>>(), [64, 32, 16, 8, 4, 2, 1]);
        assert_eq!(errs[0].1, 0.0);
        for w in errs[1..].windows(2).take(3) {
            let ratio = w[1].1 / w[0].1;
            assert!((2.5..6.0).contains(&ratio), "error should grow ~4× per doubling of the segment: {:?} → {:?}", w[0], w[1]);
        }
        assert!(errs.iter().all(|(_, e)| *e <= 2.0 * a + 1e-4));
        let spike = surface(64, 64, 0.01, |x, z| if (x - 0.315).abs() < 0.005 && (z - 0.315).abs() < 0.005 { 0.04 } else { 0.0 });
        let errs = level_errors(&spike, Vec2::ZERO, spike.size_m(), UVec2::splat(64));
        println!("spike: {errs:?}");
        assert!(errs[2..].iter().all(|(_, e)| *e > 0.5 * 0.01), "coarse levels must see the spike: {errs:?}");
        // A finest mesh coarser than the cells (max_mesh_segments), and odd counts.
        let errs = level_errors(&hill, Vec2::ZERO, hill.size_m(), UVec2::new(24, 17));
        assert_eq!(errs.iter().map(|(s, _)| (s.x, s.y)).collect::<Vec<_>>(), [(24, 17), (12, 9), (6, 5), (3, 3), (2, 2), (1, 1)]);
        assert!(errs.windows(2).all(|w| w[1].1 >= w[0].1 * 0.9), "{errs:?}");
    }

    /// Chunks tile the cells exactly, share the finest segments, and a chunk's errors are
    /// its own: a hill in one corner leaves the other chunks' coarse levels exact.
    #[test]
    fn chunks_tile_the_terrain_and_measure_their_own_relief() {
        for (cells, finest) in [(UVec2::new(256, 256), UVec2::splat(64)), (UVec2::new(96, 40), UVec2::new(64, 40)), (UVec2::new(20, 300), UVec2::new(20, 300))] {
            let (grid, chunks) = chunk_layout(cells, finest);
            assert_eq!(grid.x * grid.y, chunks.len() as u32);
            let area: u32 = chunks.iter().map(|c| (c.cells.z - c.cells.x) * (c.cells.w - c.cells.y)).sum();
            assert_eq!(area, cells.x * cells.y, "{cells}: chunks must tile the cells");
            assert!(chunks.len() as u32 <= MAX_CHUNKS * MAX_CHUNKS);
            for c in &chunks {
                assert!(c.finest.x >= 1 && c.finest.x <= c.cells.z - c.cells.x && c.finest.y <= c.cells.w - c.cells.y, "{c:?}");
                let share = (finest.x as f32 * (c.cells.z - c.cells.x) as f32 / cells.x as f32).ceil() as u32;
                assert_eq!(c.finest.x, share.min(c.cells.z - c.cells.x));
            }
        }
        let hill = surface(128, 128, 0.01, |x, z| if x < 0.3 && z < 0.3 { 0.05 * (x * 20.0).sin() * (z * 20.0).sin() } else { 0.1 });
        let (_, chunks) = chunk_layout(UVec2::splat(128), UVec2::splat(128));
        assert_eq!(chunks.len(), 16);
        for c in &chunks {
            let (o, sz) = c.rect_m(0.01);
            let errs = level_errors(&hill, o, sz, c.finest);
            let worst = errs.iter().map(|e| e.1).fold(0.0, f32::max);
            if c.cells.x == 0 && c.cells.y == 0 {
                assert!(worst > 0.01, "the hill's chunk must see it: {errs:?}");
            } else if (64..96).contains(&c.cells.x) || (64..96).contains(&c.cells.y) {
                // (Away from the hill and from the periodic wrap, which samples across the edge.)
                assert!(worst < 1e-6, "a flat chunk away from the hill: {c:?} {errs:?}");
            }
        }
    }

    /// The coarsest level within tolerance is chosen, a finer one when the camera comes closer,
    /// and the hysteresis keeps the current level until a coarser one is well within it.
    #[test]
    fn the_coarsest_level_within_tolerance_is_chosen() {
        let errs = vec![(UVec2::splat(64), 0.0001), (UVec2::splat(32), 0.0004), (UVec2::splat(16), 0.0016), (UVec2::splat(8), 0.0064)];
        // 1000 px per metre: 0.1 / 0.4 / 1.6 / 6.4 px.
        let at = |s: u32| Some(UVec2::splat(s));
        assert_eq!(choose_level(&errs, 1000.0, 0.5, None), UVec2::splat(32), "first choice: 0.4 px ≤ 0.5");
        assert_eq!(choose_level(&errs, 1000.0, 0.5, at(64)), UVec2::splat(64), "drawn: 32 is at 0.4 px > 0.7 × 0.5");
        assert_eq!(choose_level(&errs, 1000.0, 0.5, at(16)), UVec2::splat(32), "16 is at 1.6 px: refine");
        assert_eq!(choose_level(&errs, 1000.0, 0.5, at(32)), UVec2::splat(32));
        assert_eq!(choose_level(&errs, 100.0, 0.5, at(64)), UVec2::splat(16), "far: 0.16 px at 16, 0.64 at 8");
        assert_eq!(choose_level(&errs, 1.0e6, 0.5, at(8)), UVec2::splat(64), "too close for any level: the finest");
        assert_eq!(choose_level(&errs, f32::INFINITY, 0.5, at(8)), UVec2::splat(64), "a camera inside the bounds: the finest");
    }

    /// Perspective: the focal scale over the distance to the nearest point of the box;
    /// orthographic: the focal scale alone.
    #[test]
    fn pixels_per_metre_follow_the_projection() {
        let persp = Mat4::perspective_rh(std::f32::consts::FRAC_PI_2, 1.0, 0.1, 100.0);
        let px = pixels_per_metre(persp, 1000.0, Vec3::new(0.0, 3.0, 0.0), Vec3::new(-1.0, -1.0, -1.0), Vec3::ONE);
        assert!((px - 500.0 / 2.0).abs() < 1e-3, "{px}");
        assert_eq!(pixels_per_metre(persp, 1000.0, Vec3::ZERO, -Vec3::ONE, Vec3::ONE), f32::INFINITY);
        let ortho = Mat4::orthographic_rh(-2.0, 2.0, -2.0, 2.0, 0.1, 100.0);
        assert!((pixels_per_metre(ortho, 1000.0, Vec3::new(0.0, 50.0, 0.0), -Vec3::ONE, Vec3::ONE) - 250.0).abs() < 1e-3);
    }
}
