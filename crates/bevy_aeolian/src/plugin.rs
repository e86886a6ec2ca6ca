//! The Bevy plugin: main-world resources (field, clock, status, results), extraction, and the
//! render-world systems that own the [`GpuSandEngine`].
//!
//! Data flow per frame:
//! 1. main world: [`SandField`] changes are validated (errors logged, field named, nothing
//!    starts); the [`SandClock`] turns time into a whole number of steps → [`SandControl`];
//! 2. extract: [`SandControl`] is copied into the render world (always, so a paused clock
//!    really runs zero steps);
//! 3. render world `PrepareResources`: (re)build the engine when the field changed; collect
//!    finished readbacks and send them to the main world;
//! 4. `RenderGraph`, before `camera_driver`: record the steps, the height texture, and the
//!    readback copies into the frame's command encoder;
//! 5. `Cleanup`: request the maps of the copies just submitted.

use crate::gpu::{decode_stats, particle_bytes, GpuSandEngine, GpuStats, PassTimes, FIELD_FORMAT};
use aeolian_model::vegetation::{self, PlantKind, PlantSpec, WindField};
use aeolian_model::{ParamError, RunSetup, SandBed, SandParams, Scene, SceneError};
use bevy::transform::TransformSystems;
use bevy::core_pipeline::schedule::camera_driver;
use bevy::prelude::*;
use bevy::render::renderer::{RenderAdapterInfo, RenderContext, RenderDevice, RenderGraph, RenderGraphSystems, RenderQueue};
use bevy::asset::RenderAssetUsages;
use bevy::render::render_asset::RenderAssets;
use bevy::render::render_resource::{BufferId, Extent3d, PollType, TextureDimension, TextureId};
use bevy::render::storage::{GpuShaderBuffer, ShaderBuffer};
use bevy::render::texture::GpuImage;
use bevy::render::{Extract, ExtractSchedule, Render, RenderApp, RenderSystems};
use std::path::Path;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};

/// Adds the GPU sand simulation. Insert a [`SandField`] to start one.
pub struct AeolianPlugin;

/// A sand field to simulate: parameters plus its initial bed. Inserting or changing it
/// (re)starts the simulation from that bed.
#[derive(Resource, Clone, Debug)]
pub struct SandField {
    pub params: SandParams,
    pub initial_bed: SandBed,
}

impl SandField {
    /// Builds a field from a scene file's contents (`base_dir` resolves heightmap paths).
    pub fn from_scene(scene: &Scene, base_dir: &Path) -> Result<Self, SceneError> {
        Ok(Self { params: scene.params(), initial_bed: scene.build_bed(base_dir)? })
    }
}

/// A plant on the sand field, positioned by the entity's `GlobalTransform`: world X and Z
/// are the field's x and y (metres from the corner of cell (0, 0)); Y is up. Adding,
/// moving, editing or removing one re-bakes the wind field for the next frame; nothing is
/// re-baked while no plant changes. An invalid plant (porosity outside [0, 1], negative or
/// non-finite sizes) is logged with its field and left out; it never stops the simulation.
#[derive(Component, Clone, Debug, PartialEq)]
#[require(Transform, Visibility)]
pub struct Plant {
    pub kind: PlantKind,
    pub height_m: f64,
    pub breadth_m: f64,
    /// Optical porosity β in [0, 1].
    pub porosity: f64,
    /// `None`: Guan et al. (2003), 1.08 (1 − β^1.8).
    pub drag_coefficient: Option<f64>,
}

impl Plant {
    /// The plant's spec at world position `at`.
    pub fn spec(&self, at: Vec3) -> PlantSpec {
        PlantSpec {
            kind: self.kind,
            position_m: (at.x as f64, at.z as f64),
            height_m: self.height_m,
            breadth_m: self.breadth_m,
            porosity: self.porosity,
            drag_coefficient: self.drag_coefficient,
        }
    }

    /// The component and transform that stand for `spec`.
    pub fn from_spec(spec: &PlantSpec) -> (Plant, Transform) {
        (
            Plant { kind: spec.kind, height_m: spec.height_m, breadth_m: spec.breadth_m, porosity: spec.porosity, drag_coefficient: spec.drag_coefficient },
            Transform::from_xyz(spec.position_m.0 as f32, 0.0, spec.position_m.1 as f32),
        )
    }
}

/// The baked wind field of the current plants (main world copy, for tools and overlays).
#[derive(Resource, Clone, Debug, Default)]
pub struct SandVegetation {
    pub generation: u32,
    pub field: Option<Arc<WindField>>,
    pub plants: Vec<PlantSpec>,
    /// Plants left out, with the reason.
    pub rejected: Vec<ParamError>,
    /// Wall time of the last bake, seconds.
    pub bake_seconds: f64,
}

/// How the [`SandClock`] turns frames into steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SandPacing {
    /// Steps follow `Time<Virtual>` scaled by [`SandClock::time_scale`]: the clock adds each
    /// frame's virtual delta and runs the whole steps of the field's `dt_s` that it holds, at
    /// most `max_steps_per_frame`; a backlog beyond that is dropped and counted
    /// ([`SandClock::dropped_steps`]), never run late. Pausing `Time<Virtual>` pauses the sand.
    /// The same wall time gives the same number of steps at any frame rate.
    RealTime { max_steps_per_frame: u32 },
    /// `substeps_per_frame × time_scale` steps every frame, whatever the frame took: exact step
    /// counts for headless runs, tests and benchmarks.
    StepsPerFrame,
}

/// The simulation clock. The default follows real (virtual) time; headless apps step a fixed
/// number of steps per frame.
#[derive(Resource, Clone, Debug)]
pub struct SandClock {
    pub paused: bool,
    pub pacing: SandPacing,
    /// Steps per frame at `time_scale` 1 under [`SandPacing::StepsPerFrame`].
    pub substeps_per_frame: u32,
    /// Simulated seconds per virtual second (real time) or multiplier of the steps per frame.
    pub time_scale: f64,
    /// When set, stop after this many more steps (headless runs and tests).
    pub remaining_steps: Option<u64>,
    /// Under [`SandPacing::RealTime`]: adapt `max_steps_per_frame` so that frames take about
    /// this long (seconds of real time; the cap shrinks when frames run over, grows while
    /// steps are being dropped and frames are short). None: the cap stays as set.
    pub frame_budget_s: Option<f64>,
    /// Steps the real-time clock wanted but did not run (cap reached), since the app started.
    pub dropped_steps: u64,
    single_steps: u32,
    accumulator: f64,
}

/// Default cap on steps per frame under real-time pacing: 8 steps of 5 ms is 40 ms of sand
/// per frame, real time at 25 frames per second and more.
pub const DEFAULT_MAX_STEPS_PER_FRAME: u32 = 8;

impl Default for SandClock {
    fn default() -> Self {
        Self {
            paused: false,
            pacing: SandPacing::RealTime { max_steps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME },
            substeps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME,
            time_scale: 1.0,
            remaining_steps: None,
            frame_budget_s: None,
            dropped_steps: 0,
            single_steps: 0,
            accumulator: 0.0,
        }
    }
}

impl SandClock {
    /// A clock that runs `n` steps per frame (see [`SandPacing::StepsPerFrame`]).
    pub fn steps_per_frame(n: u32) -> Self {
        Self { pacing: SandPacing::StepsPerFrame, substeps_per_frame: n, ..default() }
    }

    /// A real-time clock capped at `max_steps_per_frame`, adapting the cap to `frame_budget_s`
    /// when given (see [`Self::frame_budget_s`]).
    pub fn real_time(max_steps_per_frame: u32, frame_budget_s: Option<f64>) -> Self {
        Self { pacing: SandPacing::RealTime { max_steps_per_frame }, frame_budget_s, ..default() }
    }

    /// Runs exactly one step on the next frame, paused or not.
    pub fn single_step(&mut self) {
        self.single_steps += 1;
    }

    /// The steps per frame the clock may run now: the cap under real time, the fixed count
    /// otherwise.
    pub fn steps_cap(&self) -> u32 {
        match self.pacing {
            SandPacing::RealTime { max_steps_per_frame } => max_steps_per_frame,
            SandPacing::StepsPerFrame => self.substeps_per_frame,
        }
    }

    /// Steps for a frame whose virtual time advanced by `virtual_delta_s`, for a field with
    /// steps of `dt_s`.
    pub fn take_steps(&mut self, virtual_delta_s: f64, dt_s: f64) -> u32 {
        let mut n = self.single_steps;
        self.single_steps = 0;
        if !self.paused && self.time_scale.is_finite() && self.time_scale > 0.0 {
            let want = match self.pacing {
                SandPacing::StepsPerFrame => self.substeps_per_frame as f64 * self.time_scale,
                SandPacing::RealTime { .. } if dt_s > 0.0 && virtual_delta_s.is_finite() => virtual_delta_s.max(0.0) * self.time_scale / dt_s,
                SandPacing::RealTime { .. } => 0.0,
            };
            self.accumulator += want;
            let whole = self.accumulator.floor().min(1.0e9);
            self.accumulator -= whole;
            let mut whole = whole as u64;
            if let SandPacing::RealTime { max_steps_per_frame } = self.pacing {
                if whole > max_steps_per_frame as u64 {
                    self.dropped_steps += whole - max_steps_per_frame as u64;
                    whole = max_steps_per_frame as u64;
                }
            }
            n = n.saturating_add(whole.min(u32::MAX as u64) as u32);
        }
        if let Some(rem) = self.remaining_steps.as_mut() {
            let take = (n as u64).min(*rem);
            *rem -= take;
            n = take as u32;
        }
        n
    }

    /// Under real-time pacing with a [`Self::frame_budget_s`]: moves the cap towards the
    /// budget after a frame of `frame_s` real seconds — one step fewer (a quarter fewer for
    /// large caps) when the frame ran over, one more while steps are being dropped and the
    /// frame was under it. The cap settles where the frame time crosses the budget.
    pub fn adapt_to_frame_time(&mut self, frame_s: f64, dropping: bool) {
        let (Some(budget), SandPacing::RealTime { max_steps_per_frame }) = (self.frame_budget_s, &mut self.pacing) else { return };
        if !(frame_s.is_finite() && budget > 0.0) {
            return;
        }
        if frame_s > budget {
            *max_steps_per_frame = max_steps_per_frame.saturating_sub((*max_steps_per_frame / 4).max(1)).max(1);
        } else if dropping {
            *max_steps_per_frame = max_steps_per_frame.saturating_add(1).min(100_000);
        }
    }
}

/// Simulated sand time, as a `Time<Sand>` resource: it advances by the steps recorded each
/// frame (steps × `dt_s`), so `elapsed()` is the simulated time of the running field and
/// `delta()` the sand time of the last frame. Restarts at zero with each new field.
#[derive(Clone, Copy, Debug, Default)]
pub struct Sand {
    /// Steps recorded since the field started.
    pub steps: u64,
    /// Sand seconds per real second over the last ~2 s of frames (the honest speed readout).
    pub speed: f64,
    window_sand_s: f64,
    window_real_s: f64,
}

/// Whether the simulation runs, and why not if it does not.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub enum SandStatus {
    /// No [`SandField`] yet.
    #[default]
    Idle,
    /// The field was refused; nothing runs until it is fixed.
    Invalid(ParamError),
    Running { generation: u32 },
}

/// Latest GPU counters (a frame or two behind the GPU).
#[derive(Resource, Clone, Debug, Default)]
pub struct SandStats {
    pub generation: u32,
    pub stats: GpuStats,
    /// Name of the GPU adapter running the passes.
    pub adapter: String,
    /// Sand in the initial bed, quanta: `bed + airborne` must always equal this.
    pub initial_sand: u64,
    /// The setup (calibration, kernel constants) of the running field.
    pub setup: Option<RunSetup>,
}

impl SandStats {
    /// Sand the field must hold now, quanta: the initial sand plus what sculpting added minus
    /// what it removed (as of these stats).
    pub fn expected_sand(&self) -> u64 {
        (self.initial_sand + self.stats.sculpt_added).saturating_sub(self.stats.sculpt_removed)
    }
}

/// Latest sand heights read back from the GPU, on request ([`SandReadbackRequest`]).
#[derive(Resource, Clone, Debug, Default)]
pub struct SandHeights {
    pub generation: u32,
    /// Steps done when the copy was taken.
    pub step: u64,
    /// Sand quanta per cell (bedrock is constant and known from the field).
    pub sand_q: Vec<i32>,
}

/// Set `heights = true` to read the bed back; it is cleared when [`SandHeights`] arrives.
#[derive(Resource, Clone, Debug, Default)]
pub struct SandReadbackRequest {
    pub heights: bool,
}

/// GPU data of the running field that materials can bind, as assets: the render field image
/// ([`FIELD_FORMAT`]: surface height m, sand depth m, wind-speed factor, recent surface change
/// m; one texel per cell, read with `textureLoad`) and a copy of the particle pool
/// (`aeolian_model::passes::Particle` array). New handles are made whenever a field starts.
/// The render world copies into them on the GPU when they change; nothing goes through the CPU.
#[derive(Resource, Clone, Debug, Default)]
pub struct SandTextures {
    /// The [`SandStatus::Running`] generation these belong to (0: none yet).
    pub generation: u32,
    pub field: Handle<Image>,
    pub particles: Handle<ShaderBuffer>,
    /// Grid size in cells.
    pub width: u32,
    pub height: u32,
    pub cell_size_m: f32,
    /// Particle slots.
    pub capacity: u32,
    /// Copy the particle pool into `particles` (set by whoever draws grains): one GPU copy of
    /// `capacity` × 32 bytes on each frame that ran steps.
    pub copy_particles: bool,
}

/// What the render world should do this frame (copied over every frame by extraction).
#[derive(Resource, Clone, Debug, Default)]
pub struct SandControl {
    pub generation: u32,
    pub start: Option<Arc<(RunSetup, SandBed)>>,
    pub steps_this_frame: u32,
    pub want_heights: bool,
    pub vegetation_generation: u32,
    pub vegetation: Option<Arc<WindField>>,
    pub textures: SandTextures,
    /// Sculpt requests to apply this frame (merged, one per cell).
    pub sculpt: Option<Arc<Vec<(u32, i32)>>>,
    /// Live settings change of the running field (see [`SandRetune`]).
    pub retune_generation: u32,
    pub retune: Option<Arc<RunSetup>>,
    /// Time the passes with timestamp queries ([`SandPassProfile`]).
    pub profile: bool,
}

/// Changes the running field's settings live, keeping its bed and the grains in the air: set
/// `request`; the outcome lands in `result`. Wind (u*, direction), grain diameter, roughness,
/// repose angle, flux and threshold laws, splash and drag settings apply at once; settings
/// that size or seed the buffers (grid, cell size, time step, particle budget, seed, sand
/// quantum) are refused with the reason (they need a restart: change [`SandField`]).
#[derive(Resource, Clone, Debug, Default)]
pub struct SandRetune {
    pub request: Option<SandParams>,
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
#[derive(Resource, Clone, Debug, Default)]
pub struct SandSculpt {
    pub pending: Vec<(u32, i32)>,
}

/// GPU time per pass (timestamp queries), for benchmarks and profiler overlays: set
/// `enabled`; `supported` says whether the adapter can (it needs `TIMESTAMP_QUERY`), and
/// `times` accumulates over the sampled steps (the first 64 steps of each frame, one compute
/// pass per pass kind) of the running field since profiling was turned on.
#[derive(Resource, Clone, Debug, Default)]
pub struct SandPassProfile {
    pub enabled: bool,
    pub supported: Option<bool>,
    pub times: PassTimes,
}

enum SandMessage {
    Stats { generation: u32, stats: GpuStats, adapter: String },
    PassTimes { generation: u32, supported: bool, times: PassTimes },
    Heights { generation: u32, step: u64, sand_q: Vec<i32> },
}

#[derive(Resource)]
struct SandInbox(Mutex<Receiver<SandMessage>>);

/// Render-world state: the engine of the current field.
#[derive(Resource)]
pub struct RenderSandState {
    pub engine: Option<GpuSandEngine>,
    pub generation: u32,
    vegetation_generation: u32,
    sender: Sender<SandMessage>,
    /// Field image texture the render field was last copied into.
    field_target: Option<TextureId>,
    /// Particle buffer the pool was last copied into.
    particles_target: Option<BufferId>,
    retune_generation: u32,
}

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
        let (tx, rx) = channel();
        app.init_resource::<SandClock>()
            .init_resource::<Time<Sand>>()
            .init_resource::<SandStatus>()
            .init_resource::<SandStats>()
            .init_resource::<SandHeights>()
            .init_resource::<SandReadbackRequest>()
            .init_resource::<SandControl>()
            .init_resource::<SandVegetation>()
            .init_resource::<SandTextures>()
            .init_resource::<SandSculpt>()
            .init_resource::<SandRetune>()
            .init_resource::<SandPassProfile>()
            .insert_resource(SandInbox(Mutex::new(rx)))
            .configure_sets(PostUpdate, (SandSystems::Prepare, SandSystems::Bake, SandSystems::Step).chain().after(TransformSystems::Propagate))
            .add_systems(PreUpdate, receive_results.in_set(SandSystems::Readback))
            .add_systems(PostUpdate, ((start_field, retune_field).chain().in_set(SandSystems::Prepare), bake_plants.in_set(SandSystems::Bake), drive_clock.in_set(SandSystems::Step)));
        let Some(render_app) = app.get_sub_app_mut(RenderApp) else {
            warn!("bevy_aeolian: no RenderApp (rendering disabled); the GPU simulation will not run");
            return;
        };
        render_app
            .insert_resource(RenderSandState { engine: None, generation: 0, vegetation_generation: 0, sender: tx, field_target: None, particles_target: None, retune_generation: 0 })
            .init_resource::<SandControl>()
            .add_systems(ExtractSchedule, extract_control)
            .add_systems(Render, prepare_engine.in_set(RenderSystems::PrepareResources))
            .add_systems(Render, request_maps.in_set(RenderSystems::Cleanup))
            .add_systems(RenderGraph, run_sand_passes.in_set(RenderGraphSystems::Render).before(camera_driver));
    }
}

/// Validates a new or changed [`SandField`] and hands it to the render world.
fn start_field(
    field: Option<Res<SandField>>,
    mut status: ResMut<SandStatus>,
    mut control: ResMut<SandControl>,
    mut stats: ResMut<SandStats>,
    mut textures: ResMut<SandTextures>,
    images: Option<ResMut<Assets<Image>>>,
    buffers: Option<ResMut<Assets<ShaderBuffer>>>,
    device: Option<Res<RenderDevice>>,
) {
    let Some(field) = field else { return };
    if !field.is_changed() {
        return;
    }
    let setup = RunSetup::new(&field.params, &field.initial_bed).and_then(|s| match device.as_ref() {
        Some(d) => crate::gpu::check_limits(&d.limits(), &s.kernel).map(|()| s),
        None => Ok(s),
    });
    match setup {
        Err(e) => {
            error!("bevy_aeolian: sand field refused, {e}");
            *status = SandStatus::Invalid(e);
            control.start = None;
            control.generation += 1;
        }
        Ok(setup) => {
            control.generation += 1;
            *stats = SandStats { generation: control.generation, initial_sand: field.initial_bed.total_sand(), setup: Some(setup.clone()), ..default() };
            if let (Some(mut images), Some(mut buffers)) = (images, buffers) {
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
        }
    }
}

/// Applies a [`SandRetune`] request to the running field.
fn retune_field(mut retune: ResMut<SandRetune>, field: Option<ResMut<SandField>>, status: Res<SandStatus>, mut control: ResMut<SandControl>, mut stats: ResMut<SandStats>) {
    // Look before taking: a mutable access would mark the resource changed every frame.
    if retune.request.is_none() {
        return;
    }
    let Some(new) = retune.request.take() else { return };
    let Some(mut field) = field else {
        retune.result = Some(Err(ParamError { field: "field".into(), message: "no sand field is running".into() }));
        return;
    };
    if !matches!(*status, SandStatus::Running { .. }) {
        retune.result = Some(Err(ParamError { field: "field".into(), message: "the field is not running".into() }));
        return;
    }
    if let Some(e) = restart_needed(&field.params, &new) {
        retune.result = Some(Err(e));
        return;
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

/// Re-bakes the wind field when a plant was added, changed, moved or removed, the field
/// restarted, or its settings changed live.
fn bake_plants(
    retune: Res<SandRetune>,
    field: Option<Res<SandField>>,
    status: Res<SandStatus>,
    changed: Query<(), (With<Plant>, Or<(Changed<Plant>, Changed<GlobalTransform>)>)>,
    mut removed: RemovedComponents<Plant>,
    plants: Query<(&Plant, &GlobalTransform)>,
    mut veg: ResMut<SandVegetation>,
    mut control: ResMut<SandControl>,
    mut seen_retune: Local<u32>,
) {
    let any_removed = removed.read().count() > 0;
    let Some(field) = field else { return };
    let retuned = retune.generation != *seen_retune;
    *seen_retune = retune.generation;
    let restarted = field.is_changed() || retuned;
    if !(restarted || any_removed || !changed.is_empty()) || !matches!(*status, SandStatus::Running { .. }) {
        return;
    }
    let t = std::time::Instant::now();
    let mut specs = Vec::new();
    let mut rejected = Vec::new();
    for (i, (plant, at)) in plants.iter().enumerate() {
        let spec = plant.spec(at.translation());
        match spec.validate(i) {
            Ok(()) => specs.push(spec),
            Err(e) => {
                error!("bevy_aeolian: plant left out, {e}");
                rejected.push(e);
            }
        }
    }
    let baked = vegetation::bake(&field.params, &specs).map(Arc::new);
    veg.generation += 1;
    veg.field = baked.clone();
    veg.plants = specs;
    veg.rejected = rejected;
    veg.bake_seconds = t.elapsed().as_secs_f64();
    control.vegetation_generation = veg.generation;
    control.vegetation = baked;
}

fn drive_clock(
    mut clock: ResMut<SandClock>,
    virt: Res<Time<Virtual>>,
    real: Res<Time<Real>>,
    field: Option<Res<SandField>>,
    mut sand_time: ResMut<Time<Sand>>,
    mut control: ResMut<SandControl>,
    status: Res<SandStatus>,
    req: Res<SandReadbackRequest>,
    textures: Res<SandTextures>,
    mut sculpt: ResMut<SandSculpt>,
    profile: Res<SandPassProfile>,
) {
    control.profile = profile.enabled;
    control.sculpt = None;
    if !sculpt.pending.is_empty() {
        let merged = aeolian_model::sculpt::merge_deltas(&sculpt.pending);
        sculpt.pending.clear();
        if matches!(*status, SandStatus::Running { .. }) {
            control.sculpt = Some(Arc::new(merged));
        }
    }
    let running = matches!(*status, SandStatus::Running { .. });
    let dt_s = field.as_ref().map_or(0.0, |f| f.params.dt_s);
    if field.as_ref().is_some_and(|f| f.is_changed()) {
        *sand_time = Time::default();
    }
    let dropped_before = clock.dropped_steps;
    let n = if running { clock.take_steps(virt.delta_secs_f64(), dt_s) } else { 0 };
    let dropping = clock.dropped_steps > dropped_before;
    clock.adapt_to_frame_time(real.delta_secs_f64(), dropping);
    control.steps_this_frame = n;
    let sand_dt = n as f64 * dt_s;
    sand_time.advance_by(std::time::Duration::from_secs_f64(sand_dt));
    let ctx = sand_time.context_mut();
    ctx.steps += n as u64;
    ctx.window_sand_s += sand_dt;
    ctx.window_real_s += real.delta_secs_f64();
    if ctx.window_real_s >= 2.0 {
        ctx.speed = ctx.window_sand_s / ctx.window_real_s;
        ctx.window_sand_s = 0.0;
        ctx.window_real_s = 0.0;
    }
    control.want_heights = req.heights;
    if textures.is_changed() {
        control.textures = textures.clone();
    }
}

fn receive_results(inbox: Res<SandInbox>, mut stats: ResMut<SandStats>, mut heights: ResMut<SandHeights>, mut req: ResMut<SandReadbackRequest>, control: Res<SandControl>, mut profile: ResMut<SandPassProfile>) {
    let rx = inbox.0.lock().unwrap_or_else(|p| p.into_inner());
    while let Ok(msg) = rx.try_recv() {
        match msg {
            SandMessage::Stats { generation, stats: s, adapter } if generation == control.generation => {
                stats.stats = s;
                stats.adapter = adapter;
            }
            SandMessage::Heights { generation, step, sand_q } if generation == control.generation => {
                *heights = SandHeights { generation, step, sand_q };
                req.heights = false;
            }
            SandMessage::PassTimes { generation, supported, times } if generation == control.generation => {
                profile.supported = Some(supported);
                if profile.times != times {
                    profile.times = times;
                }
            }
            _ => {}
        }
    }
}

fn extract_control(mut commands: Commands, control: Extract<Res<SandControl>>) {
    commands.insert_resource(control.clone());
}

fn prepare_engine(mut state: ResMut<RenderSandState>, control: Res<SandControl>, device: Res<RenderDevice>, queue: Res<RenderQueue>, adapter: Res<RenderAdapterInfo>) {
    if control.generation != state.generation {
        state.generation = control.generation;
        state.engine = control.start.as_ref().map(|s| GpuSandEngine::new(&device, s.0.clone(), &s.1));
        state.vegetation_generation = 0;
        state.field_target = None;
        state.particles_target = None;
        state.retune_generation = control.retune_generation;
    }
    if control.retune_generation != state.retune_generation {
        state.retune_generation = control.retune_generation;
        if let (Some(engine), Some(setup)) = (state.engine.as_mut(), control.retune.as_ref()) {
            engine.retune(&device, &queue, (**setup).clone());
            // The baked plants go back in on top (the main world re-bakes on every retune).
            state.vegetation_generation = 0;
        }
    }
    if control.vegetation_generation != state.vegetation_generation {
        state.vegetation_generation = control.vegetation_generation;
        if let Some(engine) = state.engine.as_mut() {
            engine.set_vegetation(&device, &queue, control.vegetation.as_deref());
        }
    }
    let _ = device.poll(PollType::Poll);
    let generation = state.generation;
    let RenderSandState { engine, sender, .. } = &mut *state;
    if let Some(engine) = engine.as_mut() {
        let supported = engine.set_profiling(&device, &queue, control.profile);
        if control.profile {
            let times = engine.pass_times().unwrap_or_default();
            let _ = sender.send(SandMessage::PassTimes { generation, supported, times });
        }
        if let Some(bytes) = engine.stats_staging.take() {
            let stats = decode_stats(&bytes, engine.stats_staging.step);
            engine.saw_stats(&stats);
            let _ = sender.send(SandMessage::Stats { generation, stats, adapter: adapter.0.name.clone() });
        }
        if let Some(bytes) = engine.sand_staging.take() {
            let sand_q = bytemuck::cast_slice(&bytes).to_vec();
            let _ = sender.send(SandMessage::Heights { generation, step: engine.sand_staging.step, sand_q });
        }
    }
}

/// The compute passes, recorded into the frame's encoder before any camera renders.
fn run_sand_passes(
    mut ctx: RenderContext,
    mut state: ResMut<RenderSandState>,
    control: Res<SandControl>,
    queue: Res<RenderQueue>,
    images: Res<RenderAssets<GpuImage>>,
    buffers: Res<RenderAssets<GpuShaderBuffer>>,
) {
    let generation = state.generation;
    let RenderSandState { engine, field_target, particles_target, .. } = &mut *state;
    let Some(engine) = engine.as_mut() else { return };
    let encoder = ctx.command_encoder();
    // Below threshold with nothing in flight, the saltation passes are never dispatched.
    let saltation = engine.saltation_needed();
    if let Some(list) = control.sculpt.as_ref() {
        engine.record_sculpt(encoder, &queue, list);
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
        // The pool only changes when steps run (a paused field costs no copy).
        if t.copy_particles {
            if let Some(buffer) = buffers.get(&t.particles) {
                let fresh = *particles_target != Some(buffer.buffer.id());
                if buffer.buffer.size() >= engine.particle_bytes() && (control.steps_this_frame > 0 || fresh) {
                    engine.copy_particles_to(encoder, &buffer.buffer);
                    *particles_target = Some(buffer.buffer.id());
                }
            }
        } else {
            *particles_target = None;
        }
    }
    engine.record_readback(encoder, control.want_heights);
}

fn request_maps(state: Res<RenderSandState>) {
    if let Some(engine) = state.engine.as_ref() {
        engine.request_maps();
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
}
