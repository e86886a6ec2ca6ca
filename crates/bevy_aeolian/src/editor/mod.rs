//! The editor's core, without any UI: plant placement on the displaced sand surface,
//! undoable edits (place, move, edit, delete, sculpt), scene save/load and height export.
//! It edits one field, [`edited_field`] (the one marked [`SandEditorTarget`], else the
//! lowest field entity), in that field's coordinates; plants it places are children of it.
//! [`SandEditorCorePlugin`] installs it; the egui editor ([`ui::SandEditorPlugin`], feature
//! `editor`) drives it from windows, mouse and keys. Everything here takes a `&mut World`,
//! so tools and tests can call the same paths the UI does.

#[cfg(feature = "editor")]
pub mod ui;

use crate::plugin::{plant_place, FieldFrame, Plant, SandField, SandHeights, SandReadbackRequest, SandRetune, SandSculpt, SandStats};
use crate::render::{PlantStyle, SandRenderSettings, SandSurface};
use aeolian_model::scene::{write_bed_file, write_height_png};
use aeolian_model::sculpt::{brush_delta, Brush};
use aeolian_model::{PlantKind, PlantSpec, SandBed, SandParams, Scene, Terrain};
use bevy::prelude::*;
use std::path::{Path, PathBuf};

/// Adds the editor's resources and its save system. No UI.
pub struct SandEditorCorePlugin;

impl Plugin for SandEditorCorePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<EditorHistory>().init_resource::<EditorFiles>().init_resource::<EditorScene>().add_systems(Update, finish_save);
    }
}

/// Marks the field the editor edits (without one: the lowest field entity).
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct SandEditorTarget;

/// The field the editor works on: the one marked [`SandEditorTarget`], else the lowest
/// field entity. `None` without any field.
pub fn edited_field(world: &World) -> Option<Entity> {
    let mut fields: Vec<(bool, Entity)> = world.iter_entities().filter(|e| e.contains::<SandField>()).map(|e| (!e.contains::<SandEditorTarget>(), e.id())).collect();
    fields.sort();
    fields.first().map(|(_, e)| *e)
}

/// A component of the edited field.
fn of_field<T: Component>(world: &World) -> Option<&T> {
    world.get::<T>(edited_field(world)?)
}

/// The frame of every field, in entity order (for [`plant_place`]).
fn field_frames(world: &World) -> Vec<(Entity, FieldFrame)> {
    let mut v: Vec<(Entity, FieldFrame)> = world
        .iter_entities()
        .filter_map(|e| Some((e.id(), FieldFrame::new(e.get::<SandField>()?, e.get::<GlobalTransform>()?))))
        .collect();
    v.sort_by_key(|(e, _)| *e);
    v
}

/// The plants of field `field`, with their specs in its coordinates.
pub fn field_plants(world: &mut World, field: Entity) -> Vec<(Entity, PlantSpec)> {
    let frames = field_frames(world);
    world
        .query::<(Entity, &Plant, &Transform, &GlobalTransform, Option<&ChildOf>)>()
        .iter(world)
        .filter_map(|(e, p, t, g, c)| plant_place(&frames, t, g, c).filter(|(f, _)| *f == field).map(|(_, at)| (e, p.spec(at))))
        .collect()
}

/// Stable id of a plant placed or loaded through the editor (entities change on undo/redo).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PlantId(pub u64);

/// A plant template of the palette.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantPreset {
    /// How it is drawn.
    pub style: PlantStyle,
    /// Porous plant or solid trunk.
    pub kind: PlantKind,
    /// Height, field metres.
    pub height_m: f64,
    /// Breadth (crown or trunk diameter), field metres.
    pub breadth_m: f64,
    /// Optical porosity β in [0, 1].
    pub porosity: f64,
    /// `None`: Guan et al. (2003) from the porosity.
    pub drag_coefficient: Option<f64>,
}

impl PlantPreset {
    /// Grass tussock, shrub, tree trunk and cactus (porosities from Guan et al.'s range).
    pub fn palette() -> Vec<PlantPreset> {
        vec![
            PlantPreset { style: PlantStyle::GrassTussock, kind: PlantKind::Porous, height_m: 0.10, breadth_m: 0.16, porosity: 0.4, drag_coefficient: None },
            PlantPreset { style: PlantStyle::Shrub, kind: PlantKind::Porous, height_m: 0.30, breadth_m: 0.30, porosity: 0.5, drag_coefficient: None },
            PlantPreset { style: PlantStyle::Trunk, kind: PlantKind::Trunk, height_m: 0.60, breadth_m: 0.06, porosity: 0.0, drag_coefficient: None },
            PlantPreset { style: PlantStyle::Cactus, kind: PlantKind::Trunk, height_m: 0.35, breadth_m: 0.10, porosity: 0.0, drag_coefficient: None },
        ]
    }

    /// The plant of this preset at field point (x, z).
    pub fn spec_at(&self, x: f64, z: f64) -> PlantSpec {
        PlantSpec { kind: self.kind, position_m: (x, z), height_m: self.height_m, breadth_m: self.breadth_m, porosity: self.porosity, drag_coefficient: self.drag_coefficient }
    }
}

/// One undoable change. Applying one returns its inverse.
#[derive(Clone, Debug, PartialEq)]
pub enum Edit {
    /// Place a plant.
    Spawn {
        /// Its editor id.
        id: PlantId,
        /// The plant, in field coordinates.
        spec: PlantSpec,
        /// How it is drawn (None: from the plant).
        style: Option<PlantStyle>,
    },
    /// Remove a plant.
    Despawn {
        /// Its editor id.
        id: PlantId,
    },
    /// Replace a plant's spec (a move or a parameter change).
    Set {
        /// Its editor id.
        id: PlantId,
        /// The new spec.
        spec: PlantSpec,
    },
    /// Sculpt requests (cell, quanta). The inverse asks for the opposite change; where the
    /// forward change was clamped (a lower stroke reaching bedrock) the undo adds back what
    /// was asked, and the sculpt counters say so.
    Sculpt {
        /// (cell, quanta) requests.
        delta: Vec<(u32, i32)>,
    },
}

/// Undo and redo stacks, and the id counter.
#[derive(Resource, Clone, Debug, Default)]
pub struct EditorHistory {
    /// Inverses of the edits done, last on top.
    pub undo: Vec<Edit>,
    /// Edits undone, last on top (cleared by a new edit).
    pub redo: Vec<Edit>,
    next_id: u64,
}

/// The scene the editor loaded (name and duration are kept for saving).
#[derive(Resource, Clone, Debug, Default)]
pub struct EditorScene {
    /// The scene's name.
    pub name: String,
    /// The scene's duration, s.
    pub duration_s: f64,
}

/// A save in progress (it waits for a height readback) and the last file operation's outcome,
/// for the UI to show.
#[derive(Resource, Clone, Debug, Default)]
pub struct EditorFiles {
    pending_save: Option<(PathBuf, u64, u32)>,
    /// The last save's or load's outcome, for the UI.
    pub last: Option<Result<String, String>>,
}

impl EditorFiles {
    /// A save is waiting for its height readback.
    pub fn saving(&self) -> bool {
        self.pending_save.is_some()
    }
}

/// The error of an editor call made without [`SandEditorCorePlugin`] in the app.
pub const NO_EDITOR_CORE: &str = "the editor core is not installed (add SandEditorCorePlugin)";
/// The error of an editor call that needs the sand plugin's resources ([`crate::plugin::AeolianPlugin`]).
pub const NO_SAND_PLUGIN: &str = "the sand simulation plugin is not installed (add AeolianPlugin)";

/// The error of an editor call that needs a field when none exists.
pub const NO_FIELD: &str = "no sand field is running";

/// Entity of the plant with `id`.
pub fn find_plant(world: &mut World, id: PlantId) -> Option<Entity> {
    world.query::<(Entity, &PlantId)>().iter(world).find(|(_, p)| **p == id).map(|(e, _)| e)
}

/// The spec of a plant entity in its field's coordinates (a plant of the edited field: its
/// `Transform` within the field).
pub fn plant_spec(world: &World, e: Entity) -> Option<PlantSpec> {
    let p = world.get::<Plant>(e)?;
    let t = world.get::<Transform>(e)?;
    let g = world.get::<GlobalTransform>(e).copied().unwrap_or_else(|| GlobalTransform::from(*t));
    match plant_place(&field_frames(world), t, &g, world.get::<ChildOf>(e)) {
        Some((_, at)) => Some(p.spec(at)),
        None => Some(p.spec(t.translation)),
    }
}

/// The displaced surface height at field point (x, z) of the edited field.
fn ground_y(world: &World, x: f32, z: f32) -> f32 {
    let vs = world.get_resource::<SandRenderSettings>().map(|s| s.vertical_scale).unwrap_or(1.0);
    of_field::<SandSurface>(world).and_then(|s| s.height_at(x, z)).unwrap_or(0.0) * vs
}

/// Spawns a plant of the edited field, as its child (field coordinates); a free plant at
/// those coordinates when no field exists yet.
fn spawn_plant(world: &mut World, id: PlantId, spec: &PlantSpec, style: Option<PlantStyle>) -> Entity {
    let (plant, mut tf) = Plant::from_spec(spec);
    tf.translation.y = ground_y(world, tf.translation.x, tf.translation.z);
    let field = edited_field(world);
    let mut e = world.spawn((plant, tf, id));
    if let Some(s) = style {
        e.insert(s);
    }
    if let Some(f) = field {
        e.insert(ChildOf(f));
    }
    e.id()
}

/// Applies `edit` and returns its inverse. Plants are validated first (the error names the
/// field); nothing changes on an error.
pub fn apply_edit(world: &mut World, edit: Edit) -> Result<Edit, String> {
    match edit {
        Edit::Spawn { id, spec, style } => {
            spec.validate(0).map_err(|e| e.to_string())?;
            spawn_plant(world, id, &spec, style);
            Ok(Edit::Despawn { id })
        }
        Edit::Despawn { id } => {
            let e = find_plant(world, id).ok_or(format!("plant {} not found", id.0))?;
            let spec = plant_spec(world, e).ok_or("plant without spec")?;
            let style = world.get::<PlantStyle>(e).copied();
            world.despawn(e);
            Ok(Edit::Spawn { id, spec, style })
        }
        Edit::Set { id, spec } => {
            spec.validate(0).map_err(|e| e.to_string())?;
            let e = find_plant(world, id).ok_or(format!("plant {} not found", id.0))?;
            let old = plant_spec(world, e).ok_or("plant without spec")?;
            let (plant, mut tf) = Plant::from_spec(&spec);
            tf.translation.y = ground_y(world, tf.translation.x, tf.translation.z);
            // Editor plants are children of their field: its coordinates are their Transform.
            if let Some(f) = edited_field(world) {
                world.entity_mut(e).insert(ChildOf(f));
            }
            let mut ent = world.entity_mut(e);
            // plant_spec above found both components; a game may still have removed them since.
            *ent.get_mut::<Plant>().ok_or("plant entity lost its Plant component")? = plant;
            ent.get_mut::<Transform>().ok_or("plant entity lost its Transform")?.translation = tf.translation;
            Ok(Edit::Set { id, spec: old })
        }
        Edit::Sculpt { delta } => {
            let inverse: Vec<(u32, i32)> = delta.iter().map(|&(c, d)| (c, -d)).collect();
            let field = edited_field(world).ok_or(NO_FIELD)?;
            world.get_mut::<SandSculpt>(field).ok_or(NO_SAND_PLUGIN)?.pending.extend_from_slice(&delta);
            Ok(Edit::Sculpt { delta: inverse })
        }
    }
}

/// Applies `edit` and records it for undo (clearing redo).
pub fn edit(world: &mut World, edit: Edit) -> Result<(), String> {
    if world.get_resource::<EditorHistory>().is_none() {
        return Err(NO_EDITOR_CORE.into());
    }
    let inverse = apply_edit(world, edit)?;
    record_applied(world, inverse)
}

/// Records an edit that was already applied (a drag that moved the plant live), as its inverse.
pub fn record_applied(world: &mut World, inverse: Edit) -> Result<(), String> {
    let mut h = world.get_resource_mut::<EditorHistory>().ok_or(NO_EDITOR_CORE)?;
    h.undo.push(inverse);
    h.redo.clear();
    Ok(())
}

/// Pops an edit from one stack, applies it and pushes its inverse on the other.
fn replay(world: &mut World, from_undo: bool) -> bool {
    let popped = {
        let Some(mut h) = world.get_resource_mut::<EditorHistory>() else { return false };
        if from_undo { h.undo.pop() } else { h.redo.pop() }
    };
    let Some(e) = popped else { return false };
    match apply_edit(world, e) {
        Ok(inv) => {
            let mut h = world.resource_mut::<EditorHistory>();
            if from_undo { h.redo.push(inv) } else { h.undo.push(inv) }
            true
        }
        Err(_) => false,
    }
}

/// Undoes the last edit; false if there is none (or it no longer applies, or there is no
/// editor core).
pub fn undo(world: &mut World) -> bool {
    replay(world, true)
}

/// Redoes the last undone edit.
pub fn redo(world: &mut World) -> bool {
    replay(world, false)
}

/// A fresh plant id.
pub fn new_plant_id(world: &mut World) -> Result<PlantId, String> {
    let mut h = world.get_resource_mut::<EditorHistory>().ok_or(NO_EDITOR_CORE)?;
    h.next_id += 1;
    Ok(PlantId(h.next_id))
}

/// Places a plant of `preset` at field point (x, z) (undoable) and returns its id.
pub fn place_plant(world: &mut World, preset: &PlantPreset, x: f32, z: f32) -> Result<PlantId, String> {
    let id = new_plant_id(world)?;
    edit(world, Edit::Spawn { id, spec: preset.spec_at(x as f64, z as f64), style: Some(preset.style) })?;
    Ok(id)
}

/// Scatters plants of `preset` over the disc of `radius_m` around field point (x, z) of the
/// edited field, `density_per_m2` of them where they fit (at most 500 per call), by seeded
/// Poisson-disk sampling (`aeolian_model::scatter`): no two stems closer than the preset's
/// breadth, none overlapping a plant already there. Each is its own undoable edit. Returns
/// how many were placed.
pub fn scatter_plants(world: &mut World, preset: &PlantPreset, x: f32, z: f32, radius_m: f32, density_per_m2: f32, seed: u64) -> Result<usize, String> {
    let field = edited_field(world).ok_or(NO_FIELD)?;
    let (r, density) = (radius_m.max(0.0) as f64, density_per_m2.max(0.0) as f64);
    let count = ((density * std::f64::consts::PI * r * r).round() as usize).min(500);
    let existing: Vec<(f64, f64, f64)> = field_plants(world, field).iter().map(|(_, s)| (s.position_m.0, s.position_m.1, 0.5 * s.breadth_m.max(0.0))).collect();
    let points = aeolian_model::scatter::poisson_disk((x as f64, z as f64), r, count, preset.breadth_m.max(0.0), &existing, seed);
    let mut placed = 0;
    for (px, pz) in points {
        if place_plant(world, preset, px as f32, pz as f32).is_ok() {
            placed += 1;
        }
    }
    Ok(placed)
}

/// The editor plant of the edited field nearest to field point (x, z) within `radius_m`
/// (or its own breadth).
pub fn plant_near(world: &mut World, x: f32, z: f32, radius_m: f32) -> Option<(Entity, PlantId)> {
    let field = edited_field(world)?;
    let mut best = None;
    let mut best_d = f32::INFINITY;
    for (e, spec) in field_plants(world, field) {
        let Some(id) = world.get::<PlantId>(e).copied() else { continue };
        let d = Vec2::new(spec.position_m.0 as f32 - x, spec.position_m.1 as f32 - z).length();
        if d <= radius_m.max(spec.breadth_m as f32 * 0.5) && d < best_d {
            best_d = d;
            best = Some((e, id));
        }
    }
    best
}

/// Where a world `ray` first meets the edited field's displaced surface, in that field's
/// coordinates (x, height, y) ([`pick_surface`] in the field's frame).
pub fn pick_field(world: &World, ray: Ray3d) -> Option<Vec3> {
    let field = edited_field(world)?;
    let (frame, surface) = crate::render::field_surface(world, field)?;
    let vs = world.get_resource::<SandRenderSettings>().map(|s| s.vertical_scale).unwrap_or(1.0);
    let dir = Dir3::new(frame.direction_to_field(ray.direction.as_vec3())).ok()?;
    pick_surface(surface, vs, Ray3d { origin: frame.to_field(ray.origin), direction: dir })
}

/// Where `ray` (in field coordinates: x, height, y) first meets the displaced sand surface
/// (heights × `vertical_scale`), by marching half-cell steps over the domain and bisecting the
/// crossing. `None` if it misses the field.
pub fn pick_surface(surface: &SandSurface, vertical_scale: f32, ray: Ray3d) -> Option<Vec3> {
    if surface.surface_m.is_empty() {
        return None;
    }
    let size = surface.size_m();
    let (lo, hi) = (surface.min_m * vertical_scale, surface.max_m * vertical_scale);
    let o = ray.origin;
    let d = ray.direction.as_vec3();
    // Clip the ray to the field's box.
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for (oa, da, a, b) in [(o.x, d.x, 0.0, size.x), (o.y, d.y, lo - 1e-4, hi + 1e-4), (o.z, d.z, 0.0, size.y)] {
        if da.abs() < 1e-12 {
            if oa < a || oa > b {
                return None;
            }
        } else {
            let (ta, tb) = ((a - oa) / da, (b - oa) / da);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    if !(t0 <= t1) || !t1.is_finite() {
        return None;
    }
    let above = |t: f32| {
        let p = o + d * t;
        p.y - surface.height_at(p.x, p.z).unwrap_or(0.0) * vertical_scale
    };
    let step = 0.5 * surface.cell_size_m / d.xz().length().max(1e-3);
    let mut a = t0;
    if above(a) <= 0.0 {
        return Some(o + d * a);
    }
    let mut t = t0;
    while t < t1 {
        let b = (t + step).min(t1);
        let fb = above(b);
        if fb <= 0.0 {
            let (mut l, mut r) = (a, b);
            for _ in 0..40 {
                let m = 0.5 * (l + r);
                if above(m) > 0.0 {
                    l = m;
                } else {
                    r = m;
                }
            }
            return Some(o + d * r);
        }
        a = b;
        t = b;
    }
    None
}

/// The current bed as the CPU knows it: the last readback (or the initial bed).
pub fn current_bed(world: &World) -> Option<SandBed> {
    let field = of_field::<SandField>(world)?;
    let h = of_field::<SandHeights>(world)?;
    let stats = of_field::<SandStats>(world)?;
    let mut bed = field.initial_bed.clone();
    if h.generation == stats.generation && h.sand_q.len() == bed.cell_count() {
        bed.sand_q = h.sand_q.clone();
    }
    Some(bed)
}

/// One sculpt stroke (undoable): returns the requested change in quanta (positive: sand to
/// add, negative: to remove). The GPU applies it on the next frame and counts what it really
/// added and removed (`SandStats::stats.sculpt_added` / `sculpt_removed`).
pub fn sculpt(world: &mut World, brush: &Brush) -> Result<i64, String> {
    let bed = current_bed(world).ok_or(NO_FIELD)?;
    let p = &of_field::<SandField>(world).ok_or(NO_FIELD)?.params;
    let delta = brush_delta(&bed, p.cell_size_m, p.advanced.sand_quantum_m, brush);
    let requested = delta.iter().map(|&(_, d)| d as i64).sum();
    if !delta.is_empty() {
        edit(world, Edit::Sculpt { delta })?;
    }
    Ok(requested)
}

/// Asks for a height readback and saves the scene at `path` (RON) with its bed beside it
/// (`<stem>.bed`, exact) once the heights arrive; the outcome lands in [`EditorFiles::last`].
/// Grains in flight at that moment are not part of the saved bed (the message says how many).
pub fn request_save(world: &mut World, path: &Path) -> Result<(), String> {
    if world.get_resource::<EditorFiles>().is_none() {
        return Err(NO_EDITOR_CORE.into());
    }
    let field = edited_field(world).ok_or(NO_FIELD)?;
    let stats = world.get::<SandStats>(field).ok_or(NO_SAND_PLUGIN)?;
    let (step, generation) = (stats.stats.step, stats.generation);
    world.get_mut::<SandReadbackRequest>(field).ok_or(NO_SAND_PLUGIN)?.heights = true;
    world.resource_mut::<EditorFiles>().pending_save = Some((path.to_path_buf(), step, generation));
    Ok(())
}

/// The scene of the running field with `bed` and the current plants.
pub fn scene_snapshot(world: &mut World, bed_file: &str) -> Option<Scene> {
    let field = edited_field(world)?;
    let p: SandParams = world.get::<SandField>(field)?.params.clone();
    let info = world.get_resource::<EditorScene>().cloned().unwrap_or_default();
    let mut plants: Vec<(u64, PlantSpec)> = field_plants(world, field).into_iter().map(|(e, spec)| (world.get::<PlantId>(e).map(|i| i.0).unwrap_or(e.to_bits()), spec)).collect();
    plants.sort_by_key(|(id, _)| *id);
    Some(Scene {
        name: info.name,
        grid: (p.width, p.height),
        cell_size_m: p.cell_size_m,
        grain_diameter_m: p.grain_diameter_m,
        friction_velocity_m_s: p.friction_velocity_m_s,
        wind_direction_deg: p.wind_direction_deg,
        roughness_length_m: p.roughness_length_m,
        repose_angle_deg: p.repose_angle_deg,
        dt_s: p.dt_s,
        duration_s: info.duration_s,
        max_particles: p.max_particles,
        seed: p.seed,
        terrain: Terrain::Bed { path: bed_file.to_string() },
        bedrock_depth_m: 0.0,
        advanced: p.advanced.clone(),
        plants: plants.into_iter().map(|(_, s)| s).collect(),
    })
}

/// Writes `scene` and `bed` (the bed file named by the scene's terrain, next to `path`).
pub fn write_scene(path: &Path, scene: &Scene, bed: &SandBed) -> Result<(), String> {
    let Terrain::Bed { path: bed_name } = &scene.terrain else { return Err("scene terrain is not a bed file".into()) };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    let base = path.parent().unwrap_or(Path::new("."));
    write_bed_file(&base.join(bed_name), bed)?;
    std::fs::write(path, scene.to_ron()).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn finish_save(world: &mut World) {
    let Some((path, step, generation)) = world.resource::<EditorFiles>().pending_save.clone() else { return };
    let (Some(h), Some(req), Some(stats)) = (of_field::<SandHeights>(world), of_field::<SandReadbackRequest>(world), of_field::<SandStats>(world)) else { return };
    if h.generation != generation || h.step < step || req.heights {
        return;
    }
    let (airborne, saved_step) = (stats.stats.counters.airborne(), h.step);
    let result = (|| {
        let bed = current_bed(world).ok_or("no sand field")?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("scene");
        let bed_name = format!("{stem}.bed");
        let scene = scene_snapshot(world, &bed_name).ok_or("no sand field")?;
        write_scene(&path, &scene, &bed)?;
        Ok::<_, String>(format!("saved {} ({} plants, step {}; {airborne} grains in flight not saved)", path.display(), scene.plants.len(), saved_step))
    })();
    let mut files = world.resource_mut::<EditorFiles>();
    files.pending_save = None;
    files.last = Some(result);
}

/// Removes the edited field's plants (every plant when there is no field) and spawns
/// `plants` instead, as children of the field (a scene change or reset). With the editor
/// core installed they get editor ids and the history is cleared (its edits refer to the
/// old plants).
pub fn replace_plants(world: &mut World, plants: &[PlantSpec]) {
    let old: Vec<Entity> = match edited_field(world) {
        Some(f) => field_plants(world, f).into_iter().map(|(e, _)| e).collect(),
        None => world.query_filtered::<Entity, With<Plant>>().iter(world).collect(),
    };
    for e in old {
        world.despawn(e);
    }
    let editor = world.get_resource::<EditorHistory>().is_some();
    if editor {
        *world.resource_mut::<EditorHistory>() = EditorHistory::default();
    }
    for spec in plants {
        let id = if editor { new_plant_id(world).ok() } else { None };
        if let Some(id) = id {
            spawn_plant(world, id, spec, None);
        } else {
            let (plant, tf) = Plant::from_spec(spec);
            let field = edited_field(world);
            let mut e = world.spawn((plant, tf));
            if let Some(f) = field {
                e.insert(ChildOf(f));
            }
        }
    }
}

/// Loads a scene file: restarts the edited field from it (or spawns a field at the origin),
/// replaces its plants, clears the history.
pub fn load_scene(world: &mut World, path: &Path) -> Result<(), String> {
    let sc = Scene::load(path).map_err(|e| e.to_string())?;
    let base = path.parent().unwrap_or(Path::new("."));
    let field = SandField::from_scene(&sc, base).map_err(|e| e.to_string())?;
    match edited_field(world) {
        Some(e) => {
            world.entity_mut(e).insert(field);
        }
        None => {
            world.spawn((field, Transform::IDENTITY));
        }
    }

    replace_plants(world, &sc.plants);
    world.insert_resource(EditorScene { name: sc.name.clone(), duration_s: sc.duration_s });
    Ok(())
}

/// Writes the last read-back heights as a 16-bit PNG; returns the height range (m).
pub fn export_heights(world: &World, path: &Path) -> Result<(f64, f64), String> {
    let bed = current_bed(world).ok_or(NO_FIELD)?;
    let q = of_field::<SandField>(world).ok_or(NO_FIELD)?.params.advanced.sand_quantum_m;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    write_height_png(path, &bed, q)
}

/// Queues a live settings change (see [`SandRetune`]); the outcome appears in
/// `SandRetune::result` after the next update.
pub fn tune(world: &mut World, params: SandParams) -> Result<(), String> {
    params.validate().map_err(|e| e.to_string())?;
    let field = edited_field(world).ok_or(NO_FIELD)?;
    world.get_mut::<SandRetune>(field).ok_or(NO_SAND_PLUGIN)?.request = Some(params);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A game that uses the editor functions without the editor core (or without the sand
    /// plugin) gets errors that say what to add, never a panic.
    #[test]
    fn editor_calls_without_their_plugins_return_errors() {
        let mut world = World::new();
        let preset = PlantPreset::palette().remove(0);
        assert_eq!(place_plant(&mut world, &preset, 0.1, 0.1), Err(NO_EDITOR_CORE.to_string()));
        assert_eq!(new_plant_id(&mut world), Err(NO_EDITOR_CORE.to_string()));
        assert!(edit(&mut world, Edit::Despawn { id: PlantId(1) }).is_err());
        assert_eq!(record_applied(&mut world, Edit::Despawn { id: PlantId(1) }), Err(NO_EDITOR_CORE.to_string()));
        assert!(!undo(&mut world) && !redo(&mut world));
        assert_eq!(request_save(&mut world, Path::new("x.ron")), Err(NO_EDITOR_CORE.to_string()));
        assert_eq!(tune(&mut world, SandParams::default()), Err(NO_FIELD.to_string()));
        let brush = Brush { mode: aeolian_model::sculpt::BrushMode::Raise, center_m: (0.0, 0.0), radius_m: 0.1, amount_m: 1e-3 };
        assert!(sculpt(&mut world, &brush).is_err());
        assert!(export_heights(&world, Path::new("h.png")).is_err());
        assert!(scene_snapshot(&mut world, "b.bed").is_none());
        // With the history but without the sand plugin, a sculpt edit says which is missing.
        world.insert_resource(EditorHistory::default());
        assert_eq!(apply_edit(&mut world, Edit::Sculpt { delta: vec![(0, 1)] }).err(), Some(NO_FIELD.to_string()));
        // Plants still spawn and get ids.
        replace_plants(&mut world, &[preset.spec_at(0.2, 0.2)]);
        assert_eq!(world.query::<&PlantId>().iter(&world).count(), 1);
    }
}
