//! Gameplay queries at world points: how high the sand is, which way it slopes, how deep it
//! is, how strong the wind blows ([`SandQuery`]). No drawing plugin needed.
//!
//! The GPU owns the bed; a query reads the field's latest CPU copy ([`SandQueryCache`]),
//! using the kernels' own rules (`aeolian_model::passes::bilinear_grad`, `env_of`,
//! `kernel::wind_at`), so an answer is what the grains see. A query notes the cells it read;
//! a field queried in the last [`QUERY_READBACK_FRAMES`] frames reads back every frame only
//! those cells (4 bytes each, up to `gpu::MAX_POINT_CELLS`; the whole bed once when the
//! field starts and whenever more are asked): the cells a game keeps asking about are then at
//! most two frames old (one more with pipelined rendering); a field nobody queries costs no
//! readback. [`SandSample::step`] says how old the answer's cells are.

use crate::plugin::{FieldFrame, SandField, SandHeights, SandReadbackRequest, SandStats, SandVegetation};
use aeolian_model::{kernel, passes, SandBed};
use bevy::ecs::system::SystemParam;
use bevy::prelude::*;
use crate::plugin::SandPointHeights;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Mutex;

/// Frames a field keeps reading its bed back every frame after it was last queried.
pub const QUERY_READBACK_FRAMES: u32 = 30;

/// Per field (added with [`SandField`]): the bed [`SandQuery`] reads — the initial bed, then
/// each readback — and when a query last looked at the field.
#[derive(Component, Debug, Default)]
pub struct SandQueryCache {
    /// The bed (None until the field starts): each cell as of `cell_step`.
    pub bed: Option<SandBed>,
    /// Steps of the field when each cell was last copied.
    pub cell_step: Vec<u64>,
    /// Steps of the last whole-bed copy (None: none since the field started).
    pub full_step: Option<u64>,
    /// Cells the last single-cell readback brought.
    pub point_cells_read: usize,
    generation: u32,
    /// Frame (+1) of the last query; 0: never. Atomic so that [`SandQuery`] reads only.
    last_used: AtomicU32,
    /// Cells the queries of this frame read (and of the last frame that had queries).
    wanted: Mutex<(Vec<u32>, Vec<u32>)>,
}

/// Frames counted by the query systems (for [`QUERY_READBACK_FRAMES`]).
#[derive(Resource, Debug, Default)]
pub struct SandQueryFrame(pub u32);

/// What a query found at a world point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SandSample {
    /// The field whose footprint holds the point (the lowest entity where fields overlap).
    pub field: Entity,
    /// The point in field coordinates: x, height, y (field metres; see [`FieldFrame`]).
    pub field_point: Vec3,
    /// The world point of the sand surface above or below the point.
    pub surface: Vec3,
    /// Upward unit normal of the surface, world frame.
    pub normal: Dir3,
    /// Sand above the bedrock there, world metres.
    pub sand_depth_m: f32,
    /// The wind the grains fly in at the point (world m/s; zero at and below the roughness
    /// height): the log profile with the plants' wind factor and roughness and the
    /// grain-borne feedback of the last stats.
    pub wind: Vec3,
    /// The field's steps when the oldest of the cells the answer used was copied.
    pub step: u64,
}

/// Gameplay queries on every field: `height_at`, `normal_at`, `sand_depth_at`, `wind_at` or
/// all at once with `sample`, at world points. `None` outside every field's footprint and
/// before a field runs.
///
/// ```text
/// fn footsteps(sand: SandQuery, players: Query<&Transform, With<Player>>) {
///     for t in &players {
///         if let Some(h) = sand.height_at(t.translation) { /* stand on h */ }
///     }
/// }
/// ```
#[derive(SystemParam)]
pub struct SandQuery<'w, 's> {
    fields: Query<'w, 's, (Entity, &'static SandField, &'static GlobalTransform, &'static SandQueryCache, &'static SandStats, &'static SandVegetation)>,
    frame: Res<'w, SandQueryFrame>,
}

impl SandQuery<'_, '_> {
    /// Everything at `world` (see [`SandSample`]).
    pub fn sample(&self, world: Vec3) -> Option<SandSample> {
        let mut best: Option<(Entity, FieldFrame, Vec3)> = None;
        for (e, field, at, ..) in &self.fields {
            let frame = FieldFrame::new(field, at);
            let local = frame.to_field(world);
            if frame.distance_outside(local) == 0.0 && local.is_finite() && best.is_none_or(|b| e < b.0) {
                best = Some((e, frame, local));
            }
        }
        let (e, frame, local) = best?;
        let (_, _, _, cache, stats, veg) = self.fields.get(e).ok()?;
        cache.last_used.store(self.frame.0.wrapping_add(1), Ordering::Relaxed);
        let bed = cache.bed.as_ref()?;
        // The setup's constants, with the plants switched on as the engine does when it
        // uploads a bake.
        let mut k = stats.setup.as_ref()?.kernel;
        k.vegetation = veg.field.is_some() as u32;
        k.max_cell_factor = aeolian_model::vegetation::max_cell_factor(veg.field.as_ref().map_or(&[][..], |f| &f.plants[..]));
        let k = &k;
        let (x, y) = (local.x, local.z);
        let mut cells: [usize; 5] = [0; 5];
        let mut n = 0;
        let (zs, gx, gy) = passes::bilinear_grad(k, x, y, |i| {
            cells[n.min(3)] = i;
            n += 1;
            bed.surface_q(i) as f32 * k.quantum_m
        });
        let normal = Dir3::new(frame.direction_to_world(Vec3::new(-gx, 1.0, -gy))).ok()?;
        let depth = passes::bilinear_grad(k, x, y, |i| bed.sand_q[i] as f32).0 * k.quantum_m;
        let scale = frame.direction_to_world(Vec3::X).length();
        let i = passes::cell_of(k, [x, y, 0.0]);
        cells[4] = i;
        let step = cells.iter().map(|&c| cache.cell_step.get(c).copied().unwrap_or(0)).min().unwrap_or(0);
        if let Ok(mut w) = cache.wanted.lock() {
            w.0.extend(cells.iter().map(|&c| c as u32));
        }
        let env = passes::env_of(k, bed, veg.field.as_deref(), i).at(kernel::feedback_at(k, x, y));
        let ratios: &[f32] = if stats.wind_ratio.len() >= kernel::FEEDBACK_BINS { &stats.wind_ratio } else { &k.wind_ratio };
        let u = kernel::wind_at(k, ratios, &env, local.y - env.z_bed);
        Some(SandSample {
            field: e,
            field_point: local,
            surface: frame.to_world(Vec3::new(x, zs, y)),
            normal,
            sand_depth_m: depth * scale,
            wind: frame.direction_to_world(Vec3::new(u[0], 0.0, u[1])),
            step,
        })
    }

    /// World height (y) of the sand surface above or below the world point's (x, z).
    pub fn height_at(&self, world: Vec3) -> Option<f32> {
        self.sample(world).map(|s| s.surface.y)
    }

    /// Upward unit normal of the sand surface at the world point, world frame.
    pub fn normal_at(&self, world: Vec3) -> Option<Dir3> {
        self.sample(world).map(|s| s.normal)
    }

    /// Sand above the bedrock at the world point, world metres.
    pub fn sand_depth_at(&self, world: Vec3) -> Option<f32> {
        self.sample(world).map(|s| s.sand_depth_m)
    }

    /// The wind at the world point (world m/s; see [`SandSample::wind`]).
    pub fn wind_at(&self, world: Vec3) -> Option<Vec3> {
        self.sample(world).map(|s| s.wind)
    }
}

/// Keeps each field's [`SandQueryCache`] on the latest bed: the initial bed when the field
/// (re)starts, then every whole-bed and single-cell readback of the running generation.
pub(crate) fn update_query_cache(mut fields: Query<(&SandField, &SandStats, Ref<SandHeights>, Ref<SandPointHeights>, &mut SandQueryCache)>) {
    for (field, stats, heights, points, mut cache) in &mut fields {
        if stats.setup.is_none() {
            continue;
        }
        let cache = &mut *cache;
        if cache.generation != stats.generation || cache.bed.is_none() {
            cache.generation = stats.generation;
            cache.bed = Some(field.initial_bed.clone());
            cache.cell_step = vec![0; field.initial_bed.cell_count()];
            cache.full_step = None;
        }
        let Some(bed) = cache.bed.as_mut() else { continue };
        if heights.is_changed() && heights.generation == stats.generation && bed.sand_q.len() == heights.sand_q.len() && cache.full_step.is_none_or(|s| heights.step >= s) {
            for (i, (s, &h)) in bed.sand_q.iter_mut().zip(&heights.sand_q).enumerate() {
                if heights.step >= cache.cell_step[i] {
                    *s = h;
                    cache.cell_step[i] = heights.step;
                }
            }
            cache.full_step = Some(heights.step);
        }
        if points.is_changed() && points.generation == stats.generation {
            for (&c, &v) in points.cells.iter().zip(&points.sand_q) {
                let c = c as usize;
                if c < bed.sand_q.len() && points.step >= cache.cell_step[c] {
                    bed.sand_q[c] = v;
                    cache.cell_step[c] = points.step;
                }
            }
            cache.point_cells_read = points.cells.len();
        }
    }
}

/// Asks, for the fields queried in the last [`QUERY_READBACK_FRAMES`] frames, for the cells
/// their queries read (the whole bed if it was never copied since the field started, or if
/// more cells than one point readback holds are wanted).
pub(crate) fn request_query_readbacks(mut frame: ResMut<SandQueryFrame>, mut fields: Query<(&SandQueryCache, &mut SandReadbackRequest)>) {
    frame.0 = frame.0.wrapping_add(1);
    for (cache, mut req) in &mut fields {
        let used = cache.last_used.load(Ordering::Relaxed);
        let recent = used != 0 && frame.0.wrapping_sub(used) <= QUERY_READBACK_FRAMES;
        let mut cells = match cache.wanted.lock() {
            Ok(mut w) => {
                let (now, last) = &mut *w;
                if !now.is_empty() {
                    *last = std::mem::take(now);
                }
                if recent { last.clone() } else { Vec::new() }
            }
            Err(_) => Vec::new(),
        };
        cells.sort_unstable();
        cells.dedup();
        if !recent {
            if !req.cells.is_empty() {
                req.cells.clear();
            }
            continue;
        }
        if cache.full_step.is_none() || cells.len() > crate::gpu::MAX_POINT_CELLS {
            if !req.heights {
                req.heights = true;
            }
            req.cells.clear();
        } else if req.cells != cells {
            req.cells = cells;
        }
    }
}
