//! The Bevy plugin: the field entities and their components (settings, status, results),
//! extraction, and the render-world systems that own one [`GpuSandEngine`] per field.
//!
//! A field is an entity with a [`SandField`] and a `Transform`: field metres (x, y) lie in
//! the entity's local X and Z, heights along its local Y (translation, rotation about the up
//! axis and uniform scale; [`FieldFrame`]). Any number of fields can run in one world, each
//! with its own engine, status, stats and readbacks (components on the field entity).
//!
//! Data flow per frame:
//! 1. main world: new or changed [`SandField`]s are validated (errors logged, field named,
//!    nothing starts); the [`SandClock`] turns time into a whole number of steps per field →
//!    each field's [`SandControl`];
//! 2. extract: every field's [`SandControl`] is copied into the render world (always, so a
//!    paused clock really runs zero steps); fields that are gone drop their engine;
//! 3. render world `PrepareResources`: (re)build an engine when its field changed; collect
//!    finished readbacks and send them, tagged with the field entity, to the main world;
//! 4. `RenderGraph`, before `camera_driver`: record each field's steps, height texture and
//!    readback copies into the frame's command encoder (fields in entity order);
//! 5. `Cleanup`: request the maps of the copies just submitted.

pub use crate::clock::{Sand, SandClock, SandFieldTime, SandPacing, DEFAULT_MAX_STEPS_PER_FRAME};
use crate::gpu::{decode_stats, decode_wind_ratio, particle_bytes, GpuSandEngine, GpuStats, PassTimes, FIELD_FORMAT};
use aeolian_model::vegetation::{self, PlantKind, PlantSpec, WindField};
use aeolian_model::{ParamError, RunSetup, SandBed, SandParams, Scene, SceneError};
use bevy::transform::TransformSystems;
use bevy::core_pipeline::schedule::camera_driver;
use bevy::ecs::schedule::{InternedScheduleLabel, ScheduleLabel};
use bevy::math::Affine3A;
use bevy::prelude::*;
use bevy::render::renderer::{RenderAdapterInfo, RenderContext, RenderDevice, RenderGraph, RenderGraphSystems, RenderQueue};
use bevy::asset::RenderAssetUsages;
use bevy::render::render_asset::RenderAssets;
use bevy::render::render_resource::{BufferId, Extent3d, PollType, TextureDimension, TextureId};
use bevy::render::storage::{GpuShaderBuffer, ShaderBuffer};
use bevy::render::texture::GpuImage;
use bevy::render::{Extract, ExtractSchedule, Render, RenderApp, RenderSystems};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};

/// Adds the GPU sand simulation. Spawn an entity with a [`SandField`] to start one. Its
/// main-world systems run in `PreUpdate` ([`SandSystems::Readback`]) and `PostUpdate` (the
/// rest); [`AeolianPlugin::in_schedules`] puts them elsewhere.
pub struct AeolianPlugin;

impl AeolianPlugin {
    /// The plugin with [`SandSystems::Readback`] in `readback` and `Prepare` → `Bake` →
    /// `Step` in `step` — each a schedule that runs once per frame in the main world, `step`
    /// after transform propagation (e.g. `First` and `Last`, or a game's own schedules).
    pub fn in_schedules(readback: impl ScheduleLabel, step: impl ScheduleLabel) -> AeolianScheduledPlugin {
        AeolianScheduledPlugin { readback: readback.intern(), step: step.intern() }
    }
}

/// [`AeolianPlugin`] in schedules of the game's choice ([`AeolianPlugin::in_schedules`]).
pub struct AeolianScheduledPlugin {
    readback: InternedScheduleLabel,
    step: InternedScheduleLabel,
}

impl Plugin for AeolianScheduledPlugin {
    fn build(&self, app: &mut App) {
        build_plugin(app, self.readback, self.step);
    }
}

/// A sand field to simulate: parameters plus its initial bed, on an entity whose `Transform`
/// places it in the world ([`FieldFrame`]). Inserting or changing the component (re)starts
/// that field from its bed; despawning the entity stops it and frees its GPU buffers. The
/// field's status, stats, readbacks, sculpt queue and vegetation are components on the
/// same entity, added with it.
#[derive(Component, Clone, Debug)]
#[require(Transform, Visibility, SandStatus, SandStats, SandHeights, SandReadbackRequest, SandTextures, SandVegetation, SandSculpt, SandRetune, SandPassProfile, SandFieldTime, SandControl, SandPointHeights, SandParticles, crate::query::SandQueryCache, crate::edits::SandEditQueue, crate::cpu_wind_bake::CpuWindBake)]
pub struct SandField {
    /// Settings of the simulation (grid, grains, wind, time step, modes).
    pub params: SandParams,
    /// The bed the field starts from (and restarts from when the component changes).
    pub initial_bed: SandBed,
}

impl SandField {
    /// Builds a field from a scene file's contents (`base_dir` resolves heightmap paths).
    pub fn from_scene(scene: &Scene, base_dir: &Path) -> Result<Self, SceneError> {
        Ok(Self { params: scene.params(), initial_bed: scene.build_bed(base_dir)? })
    }

    /// Size of the field in field metres (x, y).
    pub fn size_m(&self) -> Vec2 {
        Vec2::new(self.params.width as f32, self.params.height as f32) * self.params.cell_size_m as f32
    }
}

/// A field's place in the world: field point (x, y) at height z is the entity-local point
/// (x, z, y) — local X and Z span the field from the corner of cell (0, 0), local Y is up.
/// World ↔ field conversions go through the field's `GlobalTransform` (translation,
/// rotation about the up axis, uniform scale: one field metre is `scale` world metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldFrame {
    /// Field-local → world.
    pub world_from_field: Affine3A,
    /// World → field-local.
    pub field_from_world: Affine3A,
    /// Field size in field metres (x, y).
    pub size_m: Vec2,
}

impl FieldFrame {
    /// The frame of `field` placed by `at`.
    pub fn new(field: &SandField, at: &GlobalTransform) -> Self {
        let world_from_field = at.affine();
        Self { world_from_field, field_from_world: world_from_field.inverse(), size_m: field.size_m() }
    }

    /// A world point in field-local coordinates (x, height, y).
    pub fn to_field(&self, world: Vec3) -> Vec3 {
        self.field_from_world.transform_point3(world)
    }

    /// A field-local point (x, height, y) in the world.
    pub fn to_world(&self, local: Vec3) -> Vec3 {
        self.world_from_field.transform_point3(local)
    }

    /// A field-local direction in the world (not normalised: scaled with the field).
    pub fn direction_to_world(&self, local: Vec3) -> Vec3 {
        self.world_from_field.transform_vector3(local)
    }

    /// A world direction in field-local coordinates.
    pub fn direction_to_field(&self, world: Vec3) -> Vec3 {
        self.field_from_world.transform_vector3(world)
    }

    /// How far (field metres, in the ground plane) a field-local point lies outside the
    /// footprint; 0 inside.
    pub fn distance_outside(&self, local: Vec3) -> f32 {
        let dx = (-local.x).max(local.x - self.size_m.x).max(0.0);
        let dz = (-local.z).max(local.z - self.size_m.y).max(0.0);
        Vec2::new(dx, dz).length()
    }
}

/// A plant on a sand field. Which field: the field entity it is a child of (its own
/// `Transform` is then its place in field metres, exactly), otherwise the field whose
/// footprint its `GlobalTransform` stands in (the nearest footprint if none: a plant just
/// outside an open field still shelters it). Heights and breadths are field metres (a child
/// of a field scaled 2× is drawn twice as large). Positions resolve to 1 µm in field
/// coordinates, so where a field stands does not change its bake by float rounding. Adding,
/// moving, editing or removing a plant re-bakes its field's wind for the next frame;
/// nothing is re-baked while no plant changes. An invalid plant (porosity outside [0, 1],
/// negative or non-finite sizes) is logged with its field and left out; it never stops the
/// simulation.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq)]
#[require(Transform, Visibility)]
pub struct Plant {
    /// Porous (shrub, grass) or solid trunk.
    pub kind: PlantKind,
    /// Height, field metres.
    pub height_m: f64,
    /// Breadth (crown or trunk diameter), field metres.
    pub breadth_m: f64,
    /// Optical porosity β in [0, 1].
    pub porosity: f64,
    /// `None`: Guan et al. (2003), 1.08 (1 − β^1.8).
    pub drag_coefficient: Option<f64>,
}

/// Field coordinates resolve to 1 µm (see [`Plant`]).
fn round_um(x: f32) -> f64 {
    (x as f64 * 1.0e6).round() / 1.0e6
}

impl Plant {
    /// The plant's spec at field-local point `at` (x, height, y).
    pub fn spec(&self, at: Vec3) -> PlantSpec {
        PlantSpec {
            kind: self.kind,
            position_m: (round_um(at.x), round_um(at.z)),
            height_m: self.height_m,
            breadth_m: self.breadth_m,
            porosity: self.porosity,
            drag_coefficient: self.drag_coefficient,
        }
    }

    /// The component and field-local transform that stand for `spec` (spawn it as a child
    /// of the field, or at the identity field, as is).
    pub fn from_spec(spec: &PlantSpec) -> (Plant, Transform) {
        (
            Plant { kind: spec.kind, height_m: spec.height_m, breadth_m: spec.breadth_m, porosity: spec.porosity, drag_coefficient: spec.drag_coefficient },
            Transform::from_xyz(spec.position_m.0 as f32, 0.0, spec.position_m.1 as f32),
        )
    }
}

/// A field's plants and the main world's copy of their wind field. The simulation's own
/// field is baked on the GPU, in the render world, the frame the plants change; this copy
/// (for tools, [`crate::query::SandQuery`] and overlays) is baked by the CPU twin on a worker
/// thread ([`crate::cpu_wind_bake`]) and lands a few frames later.
#[derive(Component, Clone, Debug, Default)]
pub struct SandVegetation {
    /// Bumped whenever the plants handed to the simulation change.
    pub generation: u32,
    /// The CPU bake of the plants of [`Self::field_generation`] (None: no live plant, or no
    /// bake landed yet).
    pub field: Option<Arc<WindField>>,
    /// The [`Self::generation`] `field` was baked for; equal to it once the copy caught up
    /// ([`Self::is_current`]; `cpu_wind_bake::finish_cpu_bakes` waits for that).
    pub field_generation: u32,
    /// The plants in it, in field coordinates.
    pub plants: Vec<PlantSpec>,
    /// Plants left out, with the reason.
    pub rejected: Vec<ParamError>,
    /// Wall time of the last CPU bake (on its worker thread), seconds.
    pub bake_seconds: f64,
    /// How the last CPU bake went (full, or only the moved plants re-splatted).
    pub bake_stats: vegetation::BakeStats,
}

impl SandVegetation {
    /// Whether [`Self::field`] is the wind field of the current plants.
    pub fn is_current(&self) -> bool {
        self.field_generation == self.generation
    }
}

/// Whether the simulation runs, and why not if it does not.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq)]
pub enum SandStatus {
    /// Not started yet (the field entity was added this frame).
    #[default]
    Idle,
    /// The field was refused; nothing runs until it is fixed.
    Invalid(ParamError),
    /// Running; `generation` counts the field's (re)starts.
    Running {
        /// Bumped on every (re)start of the field.
        generation: u32,
    },
}

/// Latest GPU counters (a frame or two behind the GPU).
#[derive(Component, Clone, Debug, Default)]
pub struct SandStats {
    /// The field generation these stats belong to.
    pub generation: u32,
    /// The decoded GPU counters.
    pub stats: GpuStats,
    /// Name of the GPU adapter running the passes.
    pub adapter: String,
    /// Sand in the initial bed, quanta: `bed + airborne` must always equal this.
    pub initial_sand: u64,
    /// The setup (calibration, kernel constants) of the running field.
    pub setup: Option<RunSetup>,
    /// Wind-speed ratios U_fed/U_undisturbed of the wind feedback, per feedback tile and
    /// height bin (`feedback::FeedbackState::wind_ratio` layout; empty before the first
    /// readback), as of these stats.
    pub wind_ratio: Arc<Vec<f32>>,
}

impl SandStats {
    /// Sand the field must hold now, quanta: the initial sand plus what sculpting added minus
    /// what it removed (as of these stats).
    pub fn expected_sand(&self) -> u64 {
        (self.initial_sand + self.stats.sculpt_added).saturating_sub(self.stats.sculpt_removed)
    }
}

/// Latest sand heights read back from the GPU, on request ([`SandReadbackRequest`]).
#[derive(Component, Clone, Debug, Default)]
pub struct SandHeights {
    /// The field generation of the copy.
    pub generation: u32,
    /// Steps done when the copy was taken.
    pub step: u64,
    /// Sand quanta per cell (bedrock is constant and known from the field).
    pub sand_q: Vec<i32>,
}

/// Set `heights = true` to read the bed back; it is cleared when [`SandHeights`] arrives.
#[derive(Component, Clone, Debug, Default)]
pub struct SandReadbackRequest {
    /// Ask for a readback of the bed.
    pub heights: bool,
    /// Single cells to read back on the next frame (what queries asked for; at most
    /// `gpu::MAX_POINT_CELLS`), arriving as [`SandPointHeights`].
    pub cells: Vec<u32>,
    /// Ask for a copy of the particle pool ([`SandParticles`]); cleared when it arrives.
    pub particles: bool,
}

/// The latest copy of a field's particle pool, on request ([`SandReadbackRequest::particles`]):
/// every slot, in flight (`flags == passes::AIRBORNE`) or free.
#[derive(Component, Clone, Debug, Default)]
pub struct SandParticles {
    /// The field generation of the copy.
    pub generation: u32,
    /// Steps done when the copy was taken.
    pub step: u64,
    /// The pool's slots.
    pub particles: Vec<aeolian_model::passes::Particle>,
}

/// The latest single-cell readback of a field ([`SandReadbackRequest::cells`]).
#[derive(Component, Clone, Debug, Default)]
pub struct SandPointHeights {
    /// The field generation of the copy.
    pub generation: u32,
    /// Steps done when the copy was taken.
    pub step: u64,
    /// The cells copied, ascending.
    pub cells: Vec<u32>,
    /// Their sand, quanta.
    pub sand_q: Vec<i32>,
}

/// GPU data of the running field that materials can bind, as assets: the render field image
/// ([`FIELD_FORMAT`]: surface height m, sand depth m, wind-speed factor, recent surface change
/// m; one texel per cell, read with `textureLoad`) and a copy of the particle pool
/// (`aeolian_model::passes::Particle` array). New handles are made whenever a field starts.
/// The render world copies into them on the GPU when they change; nothing goes through the CPU.
#[derive(Component, Clone, Debug, Default)]
pub struct SandTextures {
    /// The [`SandStatus::Running`] generation these belong to (0: none yet).
    pub generation: u32,
    /// The render field image.
    pub field: Handle<Image>,
    /// The copy of the particle pool.
    pub particles: Handle<ShaderBuffer>,
    /// Grid size in cells.
    pub width: u32,
    /// Grid rows.
    pub height: u32,
    /// Cell size, field metres.
    pub cell_size_m: f32,
    /// Particle slots.
    pub capacity: u32,
    /// Copy the particle pool into `particles` (set by whoever draws grains): one GPU copy of
    /// `capacity` × 32 bytes on each frame that ran steps.
    pub copy_particles: bool,
}

/// What the render world should do this frame (copied over every frame by extraction).
#[derive(Component, Clone, Debug, Default)]
pub struct SandControl {
    /// Bumped on every (re)start of the field.
    pub generation: u32,
    /// The setup and bed of a (re)start (None: the field is refused).
    pub start: Option<Arc<(RunSetup, SandBed)>>,
    /// Steps to record this frame.
    pub steps_this_frame: u32,
    /// Copy the bed back this frame.
    pub want_heights: bool,
    /// Copy these cells back this frame.
    pub want_cells: Option<Arc<Vec<u32>>>,
    /// Copy the particle pool back this frame.
    pub want_particles: bool,
    /// Bumped whenever the plants change ([`SandVegetation::generation`]).
    pub vegetation_generation: u32,
    /// The field's live (validated) plants, for the render world's GPU bake.
    pub plants: Arc<Vec<PlantSpec>>,
    /// Where the render world copies the field image and the pool.
    pub textures: SandTextures,
    /// Sculpt requests to apply this frame (merged, one per cell).
    pub sculpt: Option<Arc<Vec<(u32, i32)>>>,
    /// Conserving moves (craters, footprints, tracks) to apply this frame, after the sculpt.
    pub moves: Option<Arc<Vec<aeolian_model::edit::SandMove>>>,
    /// Live settings change of the running field (see [`SandRetune`]).
    pub retune_generation: u32,
    /// The setup of the latest live change.
    pub retune: Option<Arc<RunSetup>>,
    /// Time the passes with timestamp queries ([`SandPassProfile`]).
    pub profile: bool,
}

/// Changes the running field's settings live, keeping its bed and the grains in the air: set
/// `request`; the outcome lands in `result`. Wind (u*, direction), grain diameter, roughness,
/// repose angle, flux and threshold laws, splash and drag settings apply at once; settings
/// that size or seed the buffers (grid, cell size, time step, particle budget, seed, sand
/// quantum) are refused with the reason (they need a restart: change [`SandField`]).
#[derive(Component, Clone, Debug, Default)]
pub struct SandRetune {
    /// New settings to apply on the next frame.
    pub request: Option<SandParams>,
    /// Outcome of the last request.
    pub result: Option<Result<(), ParamError>>,
    /// Bumped on every applied change.
    pub generation: u32,
}

/// Why `new` cannot replace `old` live, if it cannot.
pub fn restart_needed(old: &SandParams, new: &SandParams) -> Option<ParamError> {
    let fixed: [(&str, bool); 6] = [
        ("grid", old.width != new.width || old.height != new.height),
        ("cell_size_m", old.cell_size_m != new.cell_size_m),
        ("dt_s", old.dt_s != new.dt_s),
        ("max_particles", old.max_particles != new.max_particles),
        ("seed", old.seed != new.seed),
        ("advanced.sand_quantum_m", old.advanced.sand_quantum_m != new.advanced.sand_quantum_m),
    ];
    fixed.iter().find(|(_, changed)| *changed).map(|(field, _)| ParamError { field: field.to_string(), message: "sizes or seeds the GPU buffers: applies on reset".into() })
}

/// Queue of sculpt requests for the running field: (cell, quanta) pairs from
/// `aeolian_model::sculpt::brush_delta`. They are merged and applied on the GPU before the
/// next frame's steps; what was really added and removed is counted in
/// [`GpuStats::sculpt_added`] / [`GpuStats::sculpt_removed`], so the sand balance
/// [`SandStats::expected_sand`] stays exact.
#[derive(Component, Clone, Debug, Default)]
pub struct SandSculpt {
    /// (cell, quanta) requests, merged per cell on the next frame.
    pub pending: Vec<(u32, i32)>,
}

/// GPU time per pass (timestamp queries), for benchmarks and profiler overlays: set
/// `enabled`; `supported` says whether the adapter can (it needs `TIMESTAMP_QUERY`), and
/// `times` accumulates over the sampled steps (the first 64 steps of each frame, one compute
/// pass per pass kind) of the running field since profiling was turned on.
#[derive(Component, Clone, Debug, Default)]
pub struct SandPassProfile {
    /// Time the passes.
    pub enabled: bool,
    /// Whether the adapter has timestamp queries (None: not known yet).
    pub supported: Option<bool>,
    /// Accumulated GPU time per pass.
    pub times: PassTimes,
}

enum SandMessage {
    Stats { field: Entity, generation: u32, stats: GpuStats, wind_ratio: Arc<Vec<f32>>, adapter: String },
    PassTimes { field: Entity, generation: u32, supported: bool, times: PassTimes },
    Heights { field: Entity, generation: u32, step: u64, sand_q: Vec<i32> },
    Points { field: Entity, generation: u32, step: u64, cells: Vec<u32>, sand_q: Vec<i32> },
    Particles { field: Entity, generation: u32, step: u64, particles: Vec<aeolian_model::passes::Particle> },
}

#[derive(Resource)]
struct SandInbox(Mutex<Receiver<SandMessage>>);

/// Render-world state of one field: its engine and what was last copied where.
pub struct RenderSandState {
    /// The engine (None while the field is refused).
    pub engine: Option<GpuSandEngine>,
    /// The [`SandControl::generation`] the engine was built for.
    pub generation: u32,
    vegetation_generation: u32,
    /// Field image texture the render field was last copied into.
    field_target: Option<TextureId>,
    /// Particle buffer the pool was last copied into.
    particles_target: Option<BufferId>,
    retune_generation: u32,
}

/// Render-world state of every field, keyed by the main-world field entity (entity order
/// is the order in which the fields' passes are recorded).
#[derive(Resource)]
pub struct RenderSandFields {
    /// One entry per field entity seen in the last extraction.
    pub fields: BTreeMap<Entity, RenderSandState>,
    sender: Sender<SandMessage>,
}

/// Every field's [`SandControl`] of this frame, extracted into the render world.
#[derive(Resource, Clone, Debug, Default)]
pub struct ExtractedSandFields(pub Vec<(Entity, SandControl)>);

/// The plugin's main-world systems, so a game can order its own around them, e.g.
/// `app.add_systems(Update, read_sand.after(SandSystems::Readback))` or
/// `app.add_systems(PostUpdate, move_plants.before(SandSystems::Bake))`. Each frame, in order:
/// `Readback` (PreUpdate) → the game's Update → `Prepare` → `Bake` → `Step` (PostUpdate, after
/// transform propagation) → the render world records this frame's steps (`RenderGraph`).
/// A game may configure the sets further (`app.configure_sets(PostUpdate, SandSystems::Step.after(my_set))`).
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SandSystems {
    /// PreUpdate: what earlier frames' GPU work produced arrives — [`SandStats`],
    /// [`SandStatus`], [`SandHeights`]. Read them after this set.
    Readback,
    /// PostUpdate: a new or changed [`SandField`] is validated and started, a [`SandRetune`]
    /// applied. Change either before this set.
    Prepare,
    /// PostUpdate: [`Plant`] entities added, changed, moved or removed since the last frame
    /// are re-baked into the wind field. Move plants before this set.
    Bake,
    /// PostUpdate: the clock turns this frame's time into steps ([`SandClock`],
    /// `Time<Sand>`), which the render graph records this frame. Change the clock before it.
    Step,
    /// Update (`SandRenderPlugin`): terrain, streak and plant visuals follow the field.
    Draw,
}

impl Plugin for AeolianPlugin {
    fn build(&self, app: &mut App) {
        build_plugin(app, PreUpdate.intern(), PostUpdate.intern());
    }
}

fn build_plugin(app: &mut App, readback: InternedScheduleLabel, step: InternedScheduleLabel) {
    {
        let (tx, rx) = channel();
        app.init_resource::<SandClock>()
            .init_resource::<Time<Sand>>()
            .register_type::<SandClock>()
            .register_type::<SandFieldTime>()
            .register_type::<Plant>()
            .register_type::<SandStatus>()
            // What a saved plant is made of besides `Plant` (its place and its field): Bevy
            // 0.19 registers these only with its `reflect_auto_register` feature.
            .register_type::<Transform>()
            .register_type::<ChildOf>()
            .insert_resource(SandInbox(Mutex::new(rx)))
            .configure_sets(step, (SandSystems::Prepare, SandSystems::Bake, SandSystems::Step).chain())
            .configure_sets(PostUpdate, SandSystems::Prepare.after(TransformSystems::Propagate))
            .init_resource::<crate::query::SandQueryFrame>()
            .add_message::<crate::edits::SandEdit>()
            .add_message::<crate::edits::SandFieldEvent>()
            .add_message::<crate::edits::SandRetuneRequest>()
            .add_systems(readback, (receive_results, crate::query::update_query_cache).chain().in_set(SandSystems::Readback))
            .add_systems(step, ((start_fields, crate::edits::queue_retunes, retune_fields, crate::edits::queue_edits, crate::query::request_query_readbacks).chain().in_set(SandSystems::Prepare), (bake_plants, crate::cpu_wind_bake::run_cpu_bakes).chain().in_set(SandSystems::Bake), drive_clock.in_set(SandSystems::Step)));
        crate::scene_asset::register(app, step);
        let Some(render_app) = app.get_sub_app_mut(RenderApp) else {
            warn!("bevy_aeolian: no RenderApp (rendering disabled); the GPU simulation will not run");
            return;
        };
        render_app
            .insert_resource(RenderSandFields { fields: BTreeMap::new(), sender: tx })
            .init_resource::<ExtractedSandFields>()
            .add_systems(ExtractSchedule, extract_fields)
            .add_systems(Render, prepare_engines.in_set(RenderSystems::PrepareResources))
            .add_systems(Render, request_maps.in_set(RenderSystems::Cleanup))
            .add_systems(RenderGraph, run_sand_passes.in_set(RenderGraphSystems::Render).before(camera_driver));
    }
}

/// Validates new or changed [`SandField`]s and hands them to the render world.
#[allow(clippy::type_complexity)]
fn start_fields(
    mut fields: Query<(Entity, Ref<SandField>, &mut SandStatus, &mut SandControl, &mut SandStats, &mut SandTextures), Changed<SandField>>,
    mut images: Option<ResMut<Assets<Image>>>,
    mut buffers: Option<ResMut<Assets<ShaderBuffer>>>,
    device: Option<Res<RenderDevice>>,
    mut events: MessageWriter<crate::edits::SandFieldEvent>,
) {
    use crate::edits::SandFieldEvent;
    for (entity, field, mut status, mut control, mut stats, mut textures) in &mut fields {
        let setup = RunSetup::new(&field.params, &field.initial_bed).and_then(|s| match device.as_ref() {
            Some(d) => crate::gpu::check_limits(&d.limits(), &s.kernel).map(|()| s),
            None => Ok(s),
        });
        match setup {
            Err(e) => {
                error!("bevy_aeolian: sand field {entity} refused, {e}");
                events.write(SandFieldEvent::Refused { field: entity, error: e.clone() });
                *status = SandStatus::Invalid(e);
                control.start = None;
                control.generation += 1;
            }
            Ok(setup) => {
                control.generation += 1;
                *stats = SandStats { generation: control.generation, initial_sand: field.initial_bed.total_sand(), setup: Some(setup.clone()), ..default() };
                if let (Some(images), Some(buffers)) = (images.as_mut(), buffers.as_mut()) {
                    let (w, h, capacity) = (setup.kernel.width, setup.kernel.height, setup.kernel.capacity);
                    images.remove(&textures.field);
                    buffers.remove(&textures.particles);
                    let image = Image::new_uninit(Extent3d { width: w, height: h, depth_or_array_layers: 1 }, TextureDimension::D2, FIELD_FORMAT, RenderAssetUsages::RENDER_WORLD);
                    *textures = SandTextures {
                        generation: control.generation,
                        field: images.add(image),
                        particles: buffers.add(ShaderBuffer::with_size(particle_bytes(capacity) as usize, RenderAssetUsages::RENDER_WORLD)),
                        width: w,
                        height: h,
                        cell_size_m: setup.kernel.cell_size,
                        capacity,
                        copy_particles: textures.copy_particles,
                    };
                }
                control.start = Some(Arc::new((setup, field.initial_bed.clone())));
                *status = SandStatus::Running { generation: control.generation };
                events.write(SandFieldEvent::Started { field: entity, generation: control.generation });
            }
        }
    }
}

/// Applies each field's [`SandRetune`] request.
fn retune_fields(mut fields: Query<(&mut SandRetune, &mut SandField, &SandStatus, &mut SandControl, &mut SandStats)>) {
    for (mut retune, mut field, status, mut control, mut stats) in &mut fields {
        // Look before taking: a mutable access would mark the component changed every frame.
        if retune.request.is_none() {
            continue;
        }
        let Some(new) = retune.request.take() else { continue };
        if !matches!(*status, SandStatus::Running { .. }) {
            retune.result = Some(Err(ParamError { field: "field".into(), message: "the field is not running".into() }));
            continue;
        }
        if let Some(e) = restart_needed(&field.params, &new) {
            retune.result = Some(Err(e));
            continue;
        }
        match RunSetup::new(&new, &field.initial_bed) {
            Err(e) => retune.result = Some(Err(e)),
            Ok(setup) => {
                // Not a restart: the bed and the grains in the air stay.
                field.bypass_change_detection().params = new;
                stats.setup = Some(setup.clone());
                control.retune = Some(Arc::new(setup));
                control.retune_generation += 1;
                retune.generation += 1;
                retune.result = Some(Ok(()));
            }
        }
    }
}

/// The field a plant belongs to and its field-local place (see [`Plant`]): a child of a
/// field uses its own `Transform`; any other plant the field whose footprint contains it,
/// else the nearest (ties and overlaps: the lowest entity). `frames` in entity order.
pub fn plant_place(frames: &[(Entity, FieldFrame)], local: &Transform, global: &GlobalTransform, parent: Option<&ChildOf>) -> Option<(Entity, Vec3)> {
    if let Some(p) = parent.map(|c| c.parent()).filter(|p| frames.iter().any(|(e, _)| e == p)) {
        return Some((p, local.translation));
    }
    let world = global.translation();
    frames
        .iter()
        .map(|(e, f)| (*e, f.to_field(world), f.distance_outside(f.to_field(world))))
        .min_by(|a, b| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0)))
        .map(|(e, at, _)| (e, at))
}

/// Every plant's spec, grouped by the field it belongs to ([`plant_place`]).
pub fn assign_plants<'a>(
    frames: &[(Entity, FieldFrame)],
    plants: impl Iterator<Item = (&'a Plant, &'a Transform, &'a GlobalTransform, Option<&'a ChildOf>)>,
) -> HashMap<Entity, Vec<PlantSpec>> {
    let mut out: HashMap<Entity, Vec<PlantSpec>> = HashMap::new();
    for (plant, local, global, parent) in plants {
        if let Some((e, at)) = plant_place(frames, local, global, parent) {
            out.entry(e).or_default().push(plant.spec(at));
        }
    }
    // A fixed order (the query's order depends on spawn history): the bake sums the plants'
    // wakes in this order, so equal plant sets give bit-identical wind fields.
    for specs in out.values_mut() {
        specs.sort_by(|a, b| {
            (a.position_m.0, a.position_m.1, a.height_m, a.breadth_m, a.porosity)
                .partial_cmp(&(b.position_m.0, b.position_m.1, b.height_m, b.breadth_m, b.porosity))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
    }
    out
}

/// Hands a field's plants to the simulation (the render world bakes them on the GPU before
/// the frame's steps) and asks for the main world's CPU copy ([`crate::cpu_wind_bake`]) when
/// one of them was added, changed, moved or removed (in field coordinates), the field
/// restarted, or its settings changed live.
#[allow(clippy::type_complexity)]
fn bake_plants(
    mut fields: Query<(Entity, Ref<SandField>, Ref<GlobalTransform>, &SandStatus, &SandRetune, &mut SandVegetation, &mut SandControl, &mut crate::cpu_wind_bake::CpuWindBake)>,
    changed: Query<(), (With<Plant>, Or<(Changed<Plant>, Changed<GlobalTransform>, Changed<ChildOf>)>)>,
    mut removed: RemovedComponents<Plant>,
    plants: Query<(&Plant, &Transform, &GlobalTransform, Option<&ChildOf>)>,
    mut seen_retune: Local<HashMap<Entity, u32>>,
) {
    let any_removed = removed.read().count() > 0;
    // A field that moved re-bakes only if that changed which plants are its or where they
    // stand in it (free plants); its children move with it.
    let plants_changed = any_removed || !changed.is_empty() || fields.iter().any(|f| f.2.is_changed());
    let mut restarted = Vec::new();
    for (e, field, _, _, retune, ..) in &fields {
        let retuned = seen_retune.insert(e, retune.generation) != Some(retune.generation);
        if field.is_changed() || retuned {
            restarted.push(e);
        }
    }
    if !plants_changed && restarted.is_empty() {
        return;
    }
    let mut frames: Vec<(Entity, FieldFrame)> = fields.iter().map(|(e, f, at, ..)| (e, FieldFrame::new(&f, &at))).collect();
    frames.sort_by_key(|(e, _)| *e);
    let mut assigned = assign_plants(&frames, plants.iter());
    seen_retune.retain(|e, _| frames.iter().any(|(f, _)| f == e));
    for (e, field, _, status, _, mut veg, mut control, mut job) in &mut fields {
        let specs = assigned.remove(&e).unwrap_or_default();
        let mine_changed = restarted.contains(&e) || specs != veg.plants || veg.generation == 0;
        if !mine_changed || !matches!(*status, SandStatus::Running { .. }) {
            continue;
        }
        let mut live = Vec::new();
        let mut rejected = Vec::new();
        for (i, spec) in specs.iter().enumerate() {
            match spec.validate(i) {
                Ok(()) => live.push(spec.clone()),
                Err(err) => {
                    error!("bevy_aeolian: plant left out of sand field {e}, {err}");
                    rejected.push(err);
                }
            }
        }
        let live = Arc::new(live);
        veg.generation += 1;
        // All assigned plants (valid or not), so an unchanged set does not re-bake.
        veg.plants = specs;
        veg.rejected = rejected;
        control.vegetation_generation = veg.generation;
        control.plants = live.clone();
        // A live retune has written its settings into `field.params`.
        job.request(&field.params, live, veg.generation);
    }
}

/// Turns this frame's time into steps for every field (one [`SandClock`], one remainder per
/// field) and fills each field's [`SandControl`].
#[allow(clippy::type_complexity)]
fn drive_clock(
    mut clock: ResMut<SandClock>,
    virt: Res<Time<Virtual>>,
    real: Res<Time<Real>>,
    mut sand_time: ResMut<Time<Sand>>,
    mut primary: Local<Option<Entity>>,
    mut fields: Query<(Entity, Ref<SandField>, &SandStatus, &SandReadbackRequest, Ref<SandTextures>, &mut SandSculpt, &mut crate::edits::SandEditQueue, &SandPassProfile, &mut SandFieldTime, &mut SandControl)>,
) {
    let single = clock.begin_frame();
    let dropped_before = clock.dropped_steps;
    let mut most = 0;
    // `Time<Sand>` follows the lowest running field.
    let first = fields.iter().filter(|f| matches!(f.2, SandStatus::Running { .. })).map(|f| f.0).min();
    if first != *primary {
        *primary = first;
        *sand_time = Time::default();
    }
    for (e, field, status, req, textures, mut sculpt, mut queue, profile, mut time, mut control) in &mut fields {
        control.profile = profile.enabled;
        control.sculpt = None;
        control.moves = None;
        let running = matches!(*status, SandStatus::Running { .. });
        let mut room = field.params.cell_count();
        if !sculpt.pending.is_empty() {
            let merged = aeolian_model::sculpt::merge_deltas(&sculpt.pending);
            sculpt.pending.clear();
            if running {
                room = room.saturating_sub(merged.len());
                control.sculpt = Some(Arc::new(merged));
            }
        }
        if !running {
            queue.pending.clear();
        } else if !queue.pending.is_empty() {
            let batch = queue.take_batch(room);
            if !batch.is_empty() {
                control.moves = Some(Arc::new(batch));
            }
        }
        let dt_s = field.params.dt_s;
        if field.is_changed() {
            *time = SandFieldTime::default();
            if Some(e) == first {
                *sand_time = Time::default();
            }
        }
        let n = if running {
            let mut acc = *time.accumulator();
            let n = clock.steps_for(&mut acc, single, virt.delta_secs_f64(), dt_s);
            *time.accumulator() = acc;
            n
        } else {
            0
        };
        most = most.max(n);
        time.advance(n, dt_s, real.delta_secs_f64());
        control.steps_this_frame = n;
        if Some(e) == first {
            sand_time.advance_by(std::time::Duration::from_secs_f64(n as f64 * dt_s));
            let ctx = sand_time.context_mut();
            ctx.steps = time.steps;
            ctx.speed = time.speed;
        }
        control.want_heights = req.heights;
        control.want_particles = req.particles;
        control.want_cells = (!req.cells.is_empty()).then(|| Arc::new(req.cells.clone()));
        if textures.is_changed() {
            control.textures = (*textures).clone();
        }
    }
    clock.end_frame(most);
    let dropping = clock.dropped_steps > dropped_before;
    clock.adapt_to_frame_time(real.delta_secs_f64(), dropping);
}

#[allow(clippy::type_complexity)]
fn receive_results(inbox: Res<SandInbox>, mut fields: Query<(&SandControl, &mut SandStats, &mut SandHeights, &mut SandReadbackRequest, &mut SandPassProfile, &mut SandPointHeights, &mut SandParticles)>, mut events: MessageWriter<crate::edits::SandFieldEvent>) {
    let rx = inbox.0.lock().unwrap_or_else(|p| p.into_inner());
    while let Ok(msg) = rx.try_recv() {
        let field = match &msg {
            SandMessage::Stats { field, .. } | SandMessage::Heights { field, .. } | SandMessage::PassTimes { field, .. } | SandMessage::Points { field, .. } | SandMessage::Particles { field, .. } => *field,
        };
        // A field despawned since its copy was taken: nothing to deliver to.
        let Ok((control, mut stats, mut heights, mut req, mut profile, mut points, mut pool)) = fields.get_mut(field) else { continue };
        match msg {
            SandMessage::Stats { generation, stats: s, wind_ratio, adapter, .. } if generation == control.generation => {
                stats.stats = s;
                stats.wind_ratio = wind_ratio;
                stats.adapter = adapter;
            }
            SandMessage::Heights { generation, step, sand_q, .. } if generation == control.generation => {
                *heights = SandHeights { generation, step, sand_q };
                req.heights = false;
                events.write(crate::edits::SandFieldEvent::HeightsReady { field, step });
            }
            SandMessage::Points { generation, step, cells, sand_q, .. } if generation == control.generation => {
                *points = SandPointHeights { generation, step, cells, sand_q };
            }
            SandMessage::Particles { generation, step, particles, .. } if generation == control.generation => {
                *pool = SandParticles { generation, step, particles };
                req.particles = false;
            }
            SandMessage::PassTimes { generation, supported, times, .. } if generation == control.generation => {
                profile.supported = Some(supported);
                if profile.times != times {
                    profile.times = times;
                }
            }
            _ => {}
        }
    }
}

fn extract_fields(mut extracted: ResMut<ExtractedSandFields>, fields: Extract<Query<(Entity, &SandControl)>>) {
    extracted.0.clear();
    extracted.0.extend(fields.iter().map(|(e, c)| (e, c.clone())));
    extracted.0.sort_by_key(|(e, _)| *e);
}

fn prepare_engines(mut render: ResMut<RenderSandFields>, extracted: Res<ExtractedSandFields>, device: Res<RenderDevice>, queue: Res<RenderQueue>, adapter: Res<RenderAdapterInfo>) {
    // Fields despawned in the main world free their GPU buffers here.
    render.fields.retain(|e, _| extracted.0.iter().any(|(f, _)| f == e));
    let _ = device.poll(PollType::Poll);
    let RenderSandFields { fields, sender } = &mut *render;
    for (entity, control) in &extracted.0 {
        let state = fields.entry(*entity).or_insert_with(|| RenderSandState { engine: None, generation: 0, vegetation_generation: 0, field_target: None, particles_target: None, retune_generation: 0 });
        prepare_engine(*entity, state, control, sender, &device, &queue, &adapter);
    }
}

fn prepare_engine(field: Entity, state: &mut RenderSandState, control: &SandControl, sender: &Sender<SandMessage>, device: &RenderDevice, queue: &RenderQueue, adapter: &RenderAdapterInfo) {
    if control.generation != state.generation {
        state.generation = control.generation;
        state.engine = control.start.as_ref().map(|s| GpuSandEngine::new(device, s.0.clone(), &s.1));
        state.vegetation_generation = 0;
        state.field_target = None;
        state.particles_target = None;
        state.retune_generation = control.retune_generation;
    }
    if control.retune_generation != state.retune_generation {
        state.retune_generation = control.retune_generation;
        if let (Some(engine), Some(setup)) = (state.engine.as_mut(), control.retune.as_ref()) {
            engine.retune(device, queue, (**setup).clone());
            // The baked plants go back in on top (the main world re-bakes on every retune).
            state.vegetation_generation = 0;
        }
    }
    if control.vegetation_generation != state.vegetation_generation {
        state.vegetation_generation = control.vegetation_generation;
        if let Some(engine) = state.engine.as_mut() {
            engine.bake_vegetation(device, queue, &control.plants);
        }
    }
    let generation = state.generation;
    let Some(engine) = state.engine.as_mut() else { return };
    let supported = engine.set_profiling(device, queue, control.profile);
    if control.profile {
        let times = engine.pass_times().unwrap_or_default();
        let _ = sender.send(SandMessage::PassTimes { field, generation, supported, times });
    }
    if let Some(bytes) = engine.stats_staging.take() {
        // A copy of the wrong size (never expected) is dropped, not trusted.
        if let (Some(stats), Some(ratio)) = (decode_stats(&bytes, engine.stats_staging.step), decode_wind_ratio(&bytes, engine.stats_copy_tiles)) {
            engine.saw_stats(&stats);
            let _ = sender.send(SandMessage::Stats { field, generation, stats, wind_ratio: Arc::new(ratio), adapter: adapter.0.name.clone() });
        }
    }
    if let Some(bytes) = engine.point_staging.take() {
        let cells = std::mem::take(&mut engine.point_cells);
        if let Ok(all) = bytemuck::try_cast_slice::<u8, i32>(&bytes) {
            if all.len() >= cells.len() {
                let sand_q = all[..cells.len()].to_vec();
                let _ = sender.send(SandMessage::Points { field, generation, step: engine.point_staging.step, cells, sand_q });
            }
        }
    }
    if let Some(staging) = engine.particle_staging.as_ref() {
        if let Some(bytes) = staging.take() {
            if let Ok(all) = bytemuck::try_cast_slice::<u8, aeolian_model::passes::Particle>(&bytes) {
                let _ = sender.send(SandMessage::Particles { field, generation, step: staging.step, particles: all.to_vec() });
            }
        }
    }
    if let Some(bytes) = engine.sand_staging.take() {
        let cells = engine.setup.kernel.width as usize * engine.setup.kernel.height as usize;
        match bytemuck::try_cast_slice::<u8, i32>(&bytes) {
            Ok(sand_q) if sand_q.len() == cells => {
                let _ = sender.send(SandMessage::Heights { field, generation, step: engine.sand_staging.step, sand_q: sand_q.to_vec() });
            }
            _ => {}
        }
    }
}

/// The compute passes of every field, recorded into the frame's encoder before any camera
/// renders.
pub(crate) fn run_sand_passes(
    mut ctx: RenderContext,
    mut render: ResMut<RenderSandFields>,
    extracted: Res<ExtractedSandFields>,
    queue: Res<RenderQueue>,
    images: Res<RenderAssets<GpuImage>>,
    buffers: Res<RenderAssets<GpuShaderBuffer>>,
    device: Res<RenderDevice>,
) {
    for (entity, control) in &extracted.0 {
        let Some(state) = render.fields.get_mut(entity) else { continue };
        let generation = state.generation;
        let RenderSandState { engine, field_target, particles_target, .. } = state;
        let Some(engine) = engine.as_mut() else { continue };
        let encoder = ctx.command_encoder();
        // Below threshold with nothing in flight, the saltation passes are never dispatched.
        let saltation = engine.saltation_needed();
        if control.sculpt.is_some() || control.moves.is_some() {
            let sculpt = control.sculpt.as_deref().map_or(&[][..], |v| &v[..]);
            let moves = control.moves.as_deref().map_or(&[][..], |v| &v[..]);
            engine.record_edits(encoder, &queue, sculpt, moves);
        }
        engine.record_steps(encoder, control.steps_this_frame, saltation);
        let wrote = engine.record_write_heights(encoder, &queue);
        // Copies for materials, once the main world's assets of this generation are on the GPU.
        let t = &control.textures;
        if t.generation == generation {
            let k = &engine.setup.kernel;
            if let Some(image) = images.get(&t.field) {
                let fits = image.texture_descriptor.size.width == k.width && image.texture_descriptor.size.height == k.height && image.texture_descriptor.format == FIELD_FORMAT;
                if fits && (wrote || *field_target != Some(image.texture.id())) {
                    engine.copy_field_to(encoder, &image.texture);
                    *field_target = Some(image.texture.id());
                }
            }
            // The pool only changes when saltation steps run (a paused or idle field costs no
            // copy: its idle steps touch no grain).
            if t.copy_particles {
                if let Some(buffer) = buffers.get(&t.particles) {
                    let fresh = *particles_target != Some(buffer.buffer.id());
                    if buffer.buffer.size() >= engine.particle_bytes() && ((control.steps_this_frame > 0 && saltation) || fresh) {
                        engine.copy_particles_to(encoder, &buffer.buffer);
                        *particles_target = Some(buffer.buffer.id());
                    }
                }
            } else {
                *particles_target = None;
            }
        }
        engine.record_readback(encoder, control.want_heights);
        if let Some(cells) = control.want_cells.as_ref() {
            engine.record_point_readback(encoder, cells);
        }
        if control.want_particles {
            engine.record_particle_readback(&device, encoder);
        }
    }
}

fn request_maps(render: Res<RenderSandFields>) {
    for state in render.fields.values() {
        if let Some(engine) = state.engine.as_ref() {
            engine.request_maps();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Resource, Default)]
    struct Order(Vec<&'static str>);

    fn probe(name: &'static str) -> impl FnMut(ResMut<Order>) {
        move |mut o: ResMut<Order>| o.0.push(name)
    }

    /// The public sets run in their documented order, and a game's systems ordered against
    /// them land where it asked (here without a GPU: the plugin then only warns).
    #[test]
    fn sand_system_sets_run_in_their_documented_order() {
        let mut app = App::new();
        app.add_plugins((MinimalPlugins, AeolianPlugin)).init_resource::<Order>();
        app.add_systems(PreUpdate, (probe("readback").in_set(SandSystems::Readback), probe("after readback").after(SandSystems::Readback)));
        app.add_systems(Update, probe("update"));
        app.add_systems(PostUpdate, (
            probe("step").in_set(SandSystems::Step),
            probe("bake").in_set(SandSystems::Bake),
            probe("prepare").in_set(SandSystems::Prepare),
            probe("between").after(SandSystems::Prepare).before(SandSystems::Bake),
        ));
        app.update();
        assert_eq!(app.world().resource::<Order>().0, ["readback", "after readback", "update", "prepare", "between", "bake", "step"]);
    }

    /// In schedules of the game's choice: the readback in `First`, the step after the game's
    /// `PostUpdate`, in `Last`.
    #[test]
    fn sand_systems_run_in_the_schedules_asked_for() {
        let mut app = App::new();
        app.add_plugins((MinimalPlugins, AeolianPlugin::in_schedules(First, Last))).init_resource::<Order>();
        app.add_systems(First, probe("readback").in_set(SandSystems::Readback));
        app.add_systems(PreUpdate, probe("preupdate"));
        app.add_systems(PostUpdate, probe("postupdate"));
        app.add_systems(Last, (probe("step").in_set(SandSystems::Step), probe("prepare").in_set(SandSystems::Prepare), probe("bake").in_set(SandSystems::Bake)));
        app.update();
        assert_eq!(app.world().resource::<Order>().0, ["readback", "preupdate", "postupdate", "prepare", "bake", "step"]);
    }
}
