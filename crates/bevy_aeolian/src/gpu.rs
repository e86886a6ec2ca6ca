//! The GPU engine: buffers, pipelines and dispatch order of the passes in
//! `shaders/sand.wgsl` (each the twin of a CPU function in `aeolian_model::passes`).
//!
//! The engine only records commands into an encoder it is given; the plugin hands it the
//! `RenderContext` encoder from a `RenderGraph` system, so the simulation is ordinary render
//! work, submitted with the frame.

use aeolian_model::edit::{SandMove, MAX_MOVES_PER_BATCH};
use aeolian_model::passes::{self, Counters, Particle, COUNTER_COUNT, GPU_COUNTER_INDEX};
use aeolian_model::vegetation::{BakeStats, GpuPlant, PlantSpec};
use crate::wind_bake::GpuWindBaker;
use aeolian_model::{KernelParams, RunSetup, SandBed};
use bevy::render::renderer::RenderQueue;
use bevy::render::render_resource::*;
use wgpu::ComputePassTimestampWrites;
use bevy::render::renderer::RenderDevice;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

/// WGSL source, compiled straight into a `wgpu::ShaderModule` (no asset round trip, so the
/// passes are ready on the first frame).
pub const SAND_WGSL: &str = include_str!("shaders/sand.wgsl");

/// Format of the render field: surface height (m), sand depth (m), wind-speed factor, recent
/// surface change (m).
pub const FIELD_FORMAT: TextureFormat = TextureFormat::Rgba32Float;
/// Time scale of the reference surface behind the recent-change channel, s of simulated time.
pub const FIELD_CHANGE_TAU_S: f64 = 2.0;

/// Bytes of a particle pool of `capacity` grains (at least one slot, as the engine allocates).
pub fn particle_bytes(capacity: u32) -> u64 {
    capacity.max(1) as u64 * std::mem::size_of::<Particle>() as u64
}

/// The landing test's shortcut over the bed tiles (off only in the test that checks it
/// changes nothing); read when a field's pipelines are built.
pub use aeolian_model::bed_tiles::MARCH_SHORTCUT;
use aeolian_model::bed_tiles::{bounds as bed_tile_bounds, tile_count as bed_tile_count};

/// Checks that a field's buffers and render texture fit the adapter: a grid or pool that
/// passes the model's validation can still exceed them, and wgpu's error would stop the app.
/// The error names the scene field to change (`grid` or `max_particles`).
pub fn check_limits(limits: &WgpuLimits, k: &KernelParams) -> Result<(), aeolian_model::ParamError> {
    let err = |field: &str, message: String| Err(aeolian_model::ParamError { field: field.into(), message });
    let max_dim = limits.max_texture_dimension_2d;
    if k.width > max_dim || k.height > max_dim {
        return err("grid", format!("{}×{} cells: this adapter's textures are at most {max_dim} texels on a side", k.width, k.height));
    }
    let binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
    // The largest per-cell buffer: the wind cells (16 bytes a cell).
    let cells = k.cell_count as u64 * 16;
    if cells > binding {
        return err("grid", format!("{} cells need {cells}-byte buffers; this adapter binds at most {binding} bytes", k.cell_count));
    }
    // The largest per-slot buffer: the particle pool (32 bytes a slot).
    let pool = particle_bytes(k.capacity);
    if pool > binding {
        return err("max_particles", format!("{} slots need a {pool}-byte pool; this adapter binds at most {binding} bytes", k.capacity));
    }
    Ok(())
}

/// Workgroup size of every 1-D pass (`WG` in the shader).
const WG: u32 = 64;
/// Words of the pending-ejecta buffer per cell: count, impact x and y sums, and room for the
/// pending-cell masks (G groups × ⌈⌈cells / G⌉ / 32⌉ words < 2 × cells for any G ≤ cells).
const EJECTA_WORDS_PER_CELL: usize = 5;
/// Layout of the stats buffer (u32 words; `S_*` in the shader): the lo/hi counters, step,
/// dirty flag, then the wind feedback's launch gate, bed shear velocity (f32 bits), per-bin
/// drag sums (i64 lo/hi), smoothed stresses and wind ratios (f32 bits).
const S_STEP: usize = 34;
const S_DIRTY: usize = 35;
const S_GATE: usize = 36;
const S_BED_SHEAR: usize = 37;
/// Some cell can launch under the baked plants (`WindField::can_launch`; `tile_wind_factors`).
const S_LAUNCHABLE: usize = 38;
const S_RATIO: usize = 136;
const FEEDBACK_BINS: usize = aeolian_model::kernel::FEEDBACK_BINS;
/// Edits (`edit_take` / `edit_give`): per move of a frame the quanta given (32 words), then
/// the moves' destination weights (32 words), then the quanta moved since the start (64-bit).
const S_EDIT_GIVEN: usize = 40;
const S_EDIT_MOVED: usize = 104;
const _: () = assert!(S_EDIT_GIVEN + 2 * MAX_MOVES_PER_BATCH == S_EDIT_MOVED && S_EDIT_MOVED + 2 <= S_RATIO, "edit words (the shader's S_EDIT_*, C_EDIT_MOVED = 52)");
/// Sculpted sand (64-bit lo/hi): added, then removed.
const S_SCULPT: usize = S_RATIO + FEEDBACK_BINS;
/// The open-edge counters (inflow, outflow: 64-bit lo/hi), `passes::GPU_COUNTER_INDEX` 17–18.
const S_OPEN: usize = S_SCULPT + 4;
/// The tiled wind feedback (`FB_*` in the shader), room for every tile count a field may have
/// (so a live retune can change it): per tile and bin the drag sums (i64 lo/hi), the
/// smoothed stresses and the wind ratios (f32 bits), then per tile the bed shear (f32 bits).
/// Words 40..168 (the one-tile feedback before issue 13) are unused.
const S_FB: usize = S_OPEN + 4;
const FB_MAX_TILES: usize = aeolian_model::feedback::MAX_TILES;
const FB_RATIO: usize = S_FB + 96 * FB_MAX_TILES;
const FB_SHEAR: usize = S_FB + 128 * FB_MAX_TILES;
/// Per tile, the mean baked wind factor (f32 bits; `feedback::tile_wind_factors`).
const FB_FACTOR: usize = S_FB + 129 * FB_MAX_TILES;
/// Words of the stats buffer (counters, step, feedback tiles, edit scratch).
pub const STATS_WORDS: usize = S_FB + 130 * FB_MAX_TILES;
/// The words the CPU reads back each frame ([`decode_stats`]: counters, step, bed shear,
/// sculpt and open-edge counters), followed in the staging buffer by the wind-ratio table
/// of the field's feedback tiles ([`decode_wind_ratio`]; 128 B per tile): the rest of the
/// feedback tiles' 130 KB stays on the GPU.
pub const STATS_READBACK_WORDS: usize = S_FB;
const _: () = assert!(S_SCULPT + 4 <= STATS_READBACK_WORDS && S_OPEN + 4 <= STATS_READBACK_WORDS, "decoded words lie in the read-back part");
const _: () = assert!(S_FB == 176 && FB_RATIO == 24752 && FB_SHEAR == 32944 && FB_FACTOR == 33200, "the shader's FB_* constants");
const _: () = assert!(S_DIRTY < S_GATE, "counters overlap the feedback words");
const _: () = assert!(2 * GPU_COUNTER_INDEX[16] + 2 == S_STEP && 2 * GPU_COUNTER_INDEX[17] == S_OPEN && 2 * GPU_COUNTER_INDEX[18] == S_OPEN + 2 && COUNTER_COUNT == 19, "stats layout");

/// Submits `encoder` with copies of the byte ranges `parts` (buffer, offset, size; each buffer
/// with COPY_SRC) into one staging buffer, waits for the device and returns each range's
/// bytes. Blocks: for tests, benchmarks and tools, never for a frame (frames use [`Staging`]).
pub(crate) fn read_back_blocking(device: &RenderDevice, queue: &RenderQueue, mut encoder: CommandEncoder, parts: &[(&Buffer, u64, u64)]) -> Vec<Vec<u8>> {
    let total: u64 = parts.iter().map(|p| p.2).sum();
    let staging = device.create_buffer(&BufferDescriptor { label: Some("aeolian blocking readback"), size: total.max(4), usage: BufferUsages::MAP_READ | BufferUsages::COPY_DST, mapped_at_creation: false });
    let mut at = 0;
    for &(buffer, offset, size) in parts {
        if size > 0 {
            encoder.copy_buffer_to_buffer(buffer, offset, &staging, at, size);
        }
        at += size;
    }
    queue.submit([encoder.finish()]);
    staging.slice(..).map_async(MapMode::Read, |_| {});
    let _ = device.poll(PollType::wait_indefinitely());
    let bytes = staging.slice(..).get_mapped_range().to_vec();
    let mut at = 0;
    parts.iter().map(|&(_, _, size)| {
        let part = bytes[at as usize..(at + size) as usize].to_vec();
        at += size;
        part
    }).collect()
}

/// Workgroup counts for `threads` threads of a 1-D pass, folded into 2-D past 65535.
pub fn dispatch_size(threads: u32) -> (u32, u32) {
    let groups = threads.div_ceil(WG).max(1);
    (groups.min(65535), groups.div_ceil(65535))
}

/// Most single cells one point readback copies ([`GpuSandEngine::record_point_readback`]).
pub const MAX_POINT_CELLS: usize = 1024;

/// State of a staging buffer used for readback.
const IDLE: u8 = 0;
const COPIED: u8 = 1;
const MAPPING: u8 = 2;
const MAPPED: u8 = 3;

/// A MAP_READ buffer with a tiny state machine: copy recorded → map requested → mapped.
pub struct Staging {
    /// The MAP_READ buffer.
    pub buffer: Buffer,
    state: Arc<AtomicU8>,
    size: u64,
    /// Simulation step the copy was taken at.
    pub step: u64,
}

impl Staging {
    fn new(device: &RenderDevice, label: &'static str, size: u64) -> Self {
        let buffer = device.create_buffer(&BufferDescriptor {
            label: Some(label),
            size,
            usage: BufferUsages::MAP_READ | BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, state: Arc::new(AtomicU8::new(IDLE)), size, step: 0 }
    }

    /// No copy is in flight: a new one may be recorded.
    pub fn is_idle(&self) -> bool {
        self.state.load(Ordering::Acquire) == IDLE
    }

    /// Requests the map; call after the copy was submitted.
    pub fn request_map(&self) {
        if self.state.compare_exchange(COPIED, MAPPING, Ordering::AcqRel, Ordering::Acquire).is_ok() {
            let state = self.state.clone();
            self.buffer.slice(..).map_async(MapMode::Read, move |r| {
                // On error the data is lost: go back to idle and let the next frame try again.
                state.store(if r.is_ok() { MAPPED } else { IDLE }, Ordering::Release);
            });
        }
    }

    /// Returns the bytes if the map completed, and frees the buffer for the next copy.
    pub fn take(&self) -> Option<Vec<u8>> {
        if self.state.load(Ordering::Acquire) != MAPPED {
            return None;
        }
        let bytes = self.buffer.slice(..).get_mapped_range().to_vec();
        self.buffer.unmap();
        self.state.store(IDLE, Ordering::Release);
        Some(bytes)
    }
}

#[derive(Clone)]
struct Pipelines {
    inflow: ComputePipeline,
    entrain: ComputePipeline,
    advance: ComputePipeline,
    deposit: ComputePipeline,
    size_advance: ComputePipeline,
    impact: ComputePipeline,
    size_impact: ComputePipeline,
    bed_tiles_rebuild: ComputePipeline,
    collapse_gate: ComputePipeline,
    collapse_flux: ComputePipeline,
    collapse_apply: ComputePipeline,
    end_step: ComputePipeline,
    end_idle_steps: ComputePipeline,
    write_heights: ComputePipeline,
    sculpt: ComputePipeline,
    edit_take: ComputePipeline,
    edit_give: ComputePipeline,
    tile_wind_factors: ComputePipeline,
}

/// All GPU state of one sand field.
pub struct GpuSandEngine {
    /// Settings, calibration and kernel constants of the field.
    pub setup: RunSetup,
    /// Sand quanta per cell (atomic i32).
    pub sand: Buffer,
    /// Bedrock quanta per cell.
    pub bedrock: Buffer,
    /// The particle pool.
    pub particles: Buffer,
    /// Counters, step word, feedback tiles and edit scratch (u32 words).
    pub stats: Buffer,
    collapse_args: Buffer,
    /// Active lists (two of slots in flight, one of resting slots, one of landed slots),
    /// their lengths, and the indirect dispatch sizes of advance, deposit and impact (see
    /// `size_advance` and `size_impact` in the shader).
    lists: Buffer,
    list_counts: Buffer,
    list_args: Buffer,
    /// Per 8 × 8-cell tile an upper bound on its surface (quanta), for the march's shortcut
    /// (`bed_tile_max` in the shader; [`bed_tile_bounds`] gives its exact starting values).
    bed_tile_max: Buffer,
    kernel_buf: Buffer,
    drag_table: Buffer,
    delta: Buffer,
    /// Ejecta asked for per cell (literature splash), launched by the next entrain.
    ejecta: Buffer,
    wind_cells: Buffer,
    plant_of_cell: Buffer,
    plants: Buffer,
    plant_capacity: usize,
    /// The field's wind bake, made on its first plants; keeps its sums between bakes.
    wind_baker: Option<GpuWindBaker>,
    main_layout: BindGroupLayout,
    main_group: BindGroup,
    args_group: BindGroup,
    /// The pipelines of the current [`Modes`] (from `shader`).
    pipelines: Pipelines,
    shader: ShaderSet,
    /// The render field (Rgba32Float: surface m, sand depth m, wind factor, recent change m),
    /// written once per frame in which the bed changed; copied into the app's
    /// [`crate::plugin::SandTextures`] image for materials.
    pub field_texture: Texture,
    /// A view of `field_texture` for the write pass.
    pub field_view: TextureView,
    /// `write_heights` parameters (relaxation weight of the reference surface).
    render_params: Buffer,
    /// Reference surface for the recent-change channel, m.
    surface_ref: Buffer,
    /// Step of the last `write_heights`.
    field_written_step: u64,
    /// Sculpt requests of this frame, (cell, quanta); room for one per cell.
    sculpt_list: Buffer,
    /// Readback of the stats.
    pub stats_staging: Staging,
    /// Feedback tiles whose wind ratios the stats copy in flight holds.
    pub stats_copy_tiles: usize,
    /// Readback of the bed.
    pub sand_staging: Staging,
    /// Readback of single cells of the bed (queries, [`MAX_POINT_CELLS`] at most).
    pub point_staging: Staging,
    /// The cells the point copy in flight holds, in staging order.
    pub point_cells: Vec<u32>,
    /// Readback of the particle pool, made on the first request ([`Self::record_particle_readback`]).
    pub particle_staging: Option<Staging>,
    /// Steps recorded so far (the CPU mirror of the GPU step word).
    pub steps_recorded: u64,
    /// Grains in flight and ejecta asked for but not launched yet, in the last stats read back
    /// (see [`Self::saltation_needed`]).
    in_motion_seen: u64,
    /// Whether the baked plants may let some cell launch (see [`Self::saltation_needed`]).
    launch_watch: LaunchWatch,
    /// The bed changed since the height texture was last written.
    heights_dirty: bool,
    /// Where the bed may still be changing, for [`Self::idle_steps_quiet`].
    quiet: QuietWatch,
    /// Per-pass GPU timing, while turned on ([`Self::set_profiling`]).
    profiler: Option<PassProfiler>,
}

fn storage_entry(binding: u32, read_only: bool) -> BindGroupLayoutEntry {
    BindGroupLayoutEntry {
        binding,
        visibility: ShaderStages::COMPUTE,
        ty: BindingType::Buffer { ty: BufferBindingType::Storage { read_only }, has_dynamic_offset: false, min_binding_size: None },
        count: None,
    }
}

impl GpuSandEngine {
    /// Creates buffers and pipelines and uploads the initial bed. `setup` must come from
    /// [`RunSetup::new`] on the same `bed` (so the settings are already validated).
    pub fn new(device: &RenderDevice, setup: RunSetup, bed: &SandBed) -> Self {
        let k = setup.kernel;
        let n = bed.cell_count() as u64;
        let cap = (k.capacity as u64).max(1);
        let storage = BufferUsages::STORAGE | BufferUsages::COPY_SRC | BufferUsages::COPY_DST;
        let init = |label: &'static str, contents: &[u8], usage: BufferUsages| {
            device.create_buffer_with_data(&BufferInitDescriptor { label: Some(label), contents, usage })
        };
        let kernel_buf = init("aeolian kernel params", bytemuck::bytes_of(&k), BufferUsages::STORAGE | BufferUsages::COPY_DST);
        // COPY_DST: the GPU bake's outputs are copied in; COPY_SRC: `read_vegetation_blocking`.
        let veg_usage = BufferUsages::STORAGE | BufferUsages::COPY_DST | BufferUsages::COPY_SRC;
        let wind_cells = device.create_buffer(&BufferDescriptor { label: Some("aeolian wind cells"), size: n * 16, usage: veg_usage, mapped_at_creation: false });
        let plant_of_cell = device.create_buffer(&BufferDescriptor { label: Some("aeolian plant of cell"), size: n * 4, usage: veg_usage, mapped_at_creation: false });
        let plant_capacity = 1;
        let plants = Self::plants_buffer(device, plant_capacity);
        let drag_table = init("aeolian drag table", bytemuck::cast_slice(aeolian_model::kernel::drag_table()), BufferUsages::STORAGE);
        let bedrock = init("aeolian bedrock", bytemuck::cast_slice(&bed.bedrock_q), storage);
        let sand = init("aeolian sand", bytemuck::cast_slice(&bed.sand_q), storage);
        let bed_tile_max = init("aeolian bed tile bounds", bytemuck::cast_slice(&bed_tile_bounds(bed)), storage);
        let particles = init("aeolian particles", bytemuck::cast_slice(&vec![Particle::default(); cap as usize]), storage);
        let mut stats_init = vec![0u32; STATS_WORDS];
        stats_init[S_DIRTY] = 1;
        stats_init[S_GATE] = 1;
        stats_init[S_LAUNCHABLE] = 1;
        stats_init[S_BED_SHEAR] = k.u_star.to_bits();
        for t in 0..FB_MAX_TILES {
            for (i, r) in k.wind_ratio.iter().enumerate() {
                stats_init[FB_RATIO + t * FEEDBACK_BINS + i] = r.to_bits();
            }
            stats_init[FB_SHEAR + t] = k.u_star.to_bits();
            stats_init[FB_FACTOR + t] = 1.0f32.to_bits();
        }
        let stats = init("aeolian stats", bytemuck::cast_slice(&stats_init), storage);
        let ejecta = init("aeolian pending ejecta", bytemuck::cast_slice(&vec![0u32; EJECTA_WORDS_PER_CELL * n as usize]), BufferUsages::STORAGE | BufferUsages::COPY_DST);
        let delta = device.create_buffer(&BufferDescriptor { label: Some("aeolian collapse delta"), size: n * 4, usage: BufferUsages::STORAGE, mapped_at_creation: false });
        let collapse_args = init("aeolian collapse args", bytemuck::cast_slice(&[0u32, 1, 1]), BufferUsages::STORAGE | BufferUsages::INDIRECT);
        let lists = device.create_buffer(&BufferDescriptor { label: Some("aeolian active lists"), size: 4 * cap * 4, usage: BufferUsages::STORAGE, mapped_at_creation: false });
        let list_counts = init("aeolian list counts", bytemuck::cast_slice(&[0u32; 7]), BufferUsages::STORAGE);
        let list_args = init("aeolian advance, deposit and impact args", bytemuck::cast_slice(&[0u32, 1, 1, 0, 1, 1, 0, 1, 1]), BufferUsages::STORAGE | BufferUsages::INDIRECT);

        let field_texture = device.create_texture(&TextureDescriptor {
            label: Some("aeolian render field"),
            size: Extent3d { width: k.width, height: k.height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: TextureDimension::D2,
            format: FIELD_FORMAT,
            usage: TextureUsages::STORAGE_BINDING | TextureUsages::TEXTURE_BINDING | TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let field_view = field_texture.create_view(&TextureViewDescriptor::default());
        let render_params = init("aeolian render params", bytemuck::cast_slice(&[0.0f32; 4]), BufferUsages::STORAGE | BufferUsages::COPY_DST);
        let surface0: Vec<f32> = (0..bed.cell_count()).map(|i| bed.surface_q(i) as f32 * k.quantum_m).collect();
        let surface_ref = init("aeolian reference surface", bytemuck::cast_slice(&surface0), BufferUsages::STORAGE);
        let sculpt_list = device.create_buffer(&BufferDescriptor { label: Some("aeolian edit list"), size: n.max(1) * 16, usage: BufferUsages::STORAGE | BufferUsages::COPY_DST, mapped_at_creation: false });

        let main_layout = device.create_bind_group_layout(
            "aeolian main layout",
            &[
                storage_entry(0, true),
                storage_entry(1, true),
                storage_entry(2, false),
                storage_entry(3, false),
                storage_entry(4, false),
                storage_entry(5, false),
                BindGroupLayoutEntry {
                    binding: 6,
                    visibility: ShaderStages::COMPUTE,
                    ty: BindingType::StorageTexture { access: StorageTextureAccess::WriteOnly, format: FIELD_FORMAT, view_dimension: TextureViewDimension::D2 },
                    count: None,
                },
                storage_entry(7, true),
                storage_entry(8, true),
                storage_entry(9, true),
                storage_entry(10, true),
                storage_entry(11, false),
                storage_entry(12, true),
                storage_entry(13, false),
                storage_entry(14, true),
                storage_entry(15, false),
                storage_entry(16, false),
                storage_entry(17, false),
            ],
        );
        let args_layout = device.create_bind_group_layout("aeolian args layout", &[storage_entry(0, false), storage_entry(1, false)]);
        let main_group = Self::make_main_group(device, &main_layout, [&kernel_buf, &bedrock, &sand, &particles, &stats, &delta], &field_view, [&drag_table, &wind_cells, &plant_of_cell, &plants, &ejecta, &render_params, &surface_ref, &sculpt_list, &lists, &list_counts, &bed_tile_max]);
        let args_group = device.create_bind_group(
            "aeolian args group",
            &args_layout,
            &[BindGroupEntry { binding: 0, resource: collapse_args.as_entire_binding() }, BindGroupEntry { binding: 1, resource: list_args.as_entire_binding() }],
        );

        let module = device.create_and_validate_shader_module(ShaderModuleDescriptor { label: Some("aeolian sand.wgsl"), source: ShaderSource::Wgsl(SAND_WGSL.into()) });
        let main_pl = device.create_pipeline_layout(&PipelineLayoutDescriptor { label: Some("aeolian main"), bind_group_layouts: &[Some(&main_layout)], immediate_size: 0 });
        let gate_pl = device.create_pipeline_layout(&PipelineLayoutDescriptor { label: Some("aeolian gate"), bind_group_layouts: &[Some(&main_layout), Some(&args_layout)], immediate_size: 0 });
        let mut shader = ShaderSet { module, main_layout: main_pl, gate_layout: gate_pl, built: Vec::new() };
        let pipelines = shader.pipelines(device, Modes::of(&k));
        Self {
            stats_staging: Staging::new(device, "aeolian stats staging", ((STATS_READBACK_WORDS + FEEDBACK_BINS * FB_MAX_TILES) * 4) as u64),
            stats_copy_tiles: 1,
            sand_staging: Staging::new(device, "aeolian sand staging", n * 4),
            point_staging: Staging::new(device, "aeolian point staging", (MAX_POINT_CELLS * 4) as u64),
            point_cells: Vec::new(),
            particle_staging: None,
            setup,
            sand,
            bedrock,
            particles,
            stats,
            collapse_args,
            lists,
            list_counts,
            list_args,
            bed_tile_max,
            kernel_buf,
            drag_table,
            delta,
            ejecta,
            wind_cells,
            plant_of_cell,
            plants,
            plant_capacity,
            wind_baker: None,
            main_layout,
            main_group,
            args_group,
            pipelines,
            shader,
            field_texture,
            field_view,
            render_params,
            surface_ref,
            field_written_step: 0,
            sculpt_list,
            steps_recorded: 0,
            in_motion_seen: 0,
            launch_watch: LaunchWatch::default(),
            heights_dirty: true,
            quiet: QuietWatch::default(),
            profiler: None,
        }
    }

    fn plants_buffer(device: &RenderDevice, capacity: usize) -> Buffer {
        device.create_buffer(&BufferDescriptor {
            label: Some("aeolian plants"),
            size: (capacity.max(1) * std::mem::size_of::<GpuPlant>()) as u64,
            usage: BufferUsages::STORAGE | BufferUsages::COPY_DST | BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn make_main_group(device: &RenderDevice, layout: &BindGroupLayout, b: [&Buffer; 6], field: &TextureView, v: [&Buffer; 11]) -> BindGroup {
        device.create_bind_group(
            "aeolian main group",
            layout,
            &[
                BindGroupEntry { binding: 0, resource: b[0].as_entire_binding() },
                BindGroupEntry { binding: 1, resource: b[1].as_entire_binding() },
                BindGroupEntry { binding: 2, resource: b[2].as_entire_binding() },
                BindGroupEntry { binding: 3, resource: b[3].as_entire_binding() },
                BindGroupEntry { binding: 4, resource: b[4].as_entire_binding() },
                BindGroupEntry { binding: 5, resource: b[5].as_entire_binding() },
                BindGroupEntry { binding: 6, resource: BindingResource::TextureView(field) },
                BindGroupEntry { binding: 7, resource: v[0].as_entire_binding() },
                BindGroupEntry { binding: 8, resource: v[1].as_entire_binding() },
                BindGroupEntry { binding: 9, resource: v[2].as_entire_binding() },
                BindGroupEntry { binding: 10, resource: v[3].as_entire_binding() },
                BindGroupEntry { binding: 11, resource: v[4].as_entire_binding() },
                BindGroupEntry { binding: 12, resource: v[5].as_entire_binding() },
                BindGroupEntry { binding: 13, resource: v[6].as_entire_binding() },
                BindGroupEntry { binding: 14, resource: v[7].as_entire_binding() },
                BindGroupEntry { binding: 15, resource: v[8].as_entire_binding() },
                BindGroupEntry { binding: 16, resource: v[9].as_entire_binding() },
                BindGroupEntry { binding: 17, resource: v[10].as_entire_binding() },
            ],
        )
    }

    /// Bakes `plants` (valid per `PlantSpec::validate`; inert ones are skipped) into the
    /// kernels' wind field on the GPU ([`GpuWindBaker`], which re-splats only the plants that
    /// changed since the last call), then the feedback tiles' mean wind factors
    /// (`tile_wind_factors`), and switches the kernels' plants on or off. Submits its own
    /// command buffer (the bake's uploads are per submission), so it takes effect with the
    /// next recorded step; nothing is read back. The CPU twin is
    /// [`aeolian_model::vegetation::WindBaker`] with [`aeolian_model::feedback::tile_wind_factors`]
    /// (GPU test `plugin_simulates_on_the_gpu_bake`).
    pub fn bake_vegetation(&mut self, device: &RenderDevice, queue: &RenderQueue, plants: &[PlantSpec]) -> BakeStats {
        let n = self.setup.kernel.cell_count as u64;
        let baker = self.wind_baker.get_or_insert_with(|| GpuWindBaker::new(device, n as u32));
        let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("aeolian wind bake") });
        let (live, stats) = baker.bake(device, queue, &mut encoder, &self.setup.params, plants);
        let k: &mut KernelParams = &mut self.setup.kernel;
        k.vegetation = u32::from(!live.is_empty());
        k.plant_count = live.len() as u32;
        k.max_cell_factor = aeolian_model::vegetation::max_cell_factor(&live);
        let tiles = (k.fb_tiles_x * k.fb_tiles_y) as usize;
        queue.write_buffer(&self.kernel_buf, 0, bytemuck::bytes_of(&self.setup.kernel));
        self.pipelines = self.shader.pipelines(device, Modes::of(&self.setup.kernel));
        // `tile_wind_factors` sets the flag again if some cell of the new bake can launch.
        queue.write_buffer(&self.stats, (S_LAUNCHABLE * 4) as u64, bytemuck::bytes_of(&u32::from(live.is_empty())));
        self.launch_watch = if live.is_empty() { LaunchWatch::default() } else { LaunchWatch { baked_step: Some(self.steps_recorded), shut: false } };
        if live.is_empty() {
            queue.write_buffer(&self.stats, (FB_FACTOR * 4) as u64, bytemuck::cast_slice(&vec![1.0f32; tiles]));
        } else {
            if live.len() > self.plant_capacity {
                self.plant_capacity = live.len().next_power_of_two();
                self.plants = Self::plants_buffer(device, self.plant_capacity);
                self.main_group = Self::make_main_group(
                    device,
                    &self.main_layout,
                    [&self.kernel_buf, &self.bedrock, &self.sand, &self.particles, &self.stats, &self.delta],
                    &self.field_view,
                    [&self.drag_table, &self.wind_cells, &self.plant_of_cell, &self.plants, &self.ejecta, &self.render_params, &self.surface_ref, &self.sculpt_list, &self.lists, &self.list_counts, &self.bed_tile_max],
                );
            }
            queue.write_buffer(&self.plants, 0, bytemuck::cast_slice(&live));
            encoder.copy_buffer_to_buffer(&baker.outputs.cells, 0, &self.wind_cells, 0, 16 * n);
            encoder.copy_buffer_to_buffer(&baker.outputs.plant_of_cell, 0, &self.plant_of_cell, 0, 4 * n);
            let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor { label: Some("aeolian tile wind factors"), timestamp_writes: None });
            pass.set_bind_group(0, &self.main_group, &[]);
            pass.set_pipeline(&self.pipelines.tile_wind_factors);
            pass.dispatch_workgroups(tiles as u32, 1, 1);
        }
        // Trunk cells hold their sand (`passes::collapse`: none moves into or out of a trunk),
        // so a changed plant set may free a slope: open the collapse gate, as the CPU twin's
        // `set_plants` marks its bed dirty. (Applied before this submission's commands.)
        self.mark_bed_active(queue);
        queue.submit([encoder.finish()]);
        // The wind-factor channel of the render field changed.
        self.heights_dirty = true;
        stats
    }

    /// Reads back what the kernels' plants are now (blocking; tests and tools): per cell
    /// [factor, z0, ratio, flags], the cell → plant map, the plants and the feedback tiles'
    /// mean wind factors.
    pub fn read_vegetation_blocking(&self, device: &RenderDevice, queue: &RenderQueue) -> (Vec<[f32; 4]>, Vec<i32>, Vec<GpuPlant>, Vec<f32>) {
        let k = &self.setup.kernel;
        let (n, plants, tiles) = (k.cell_count as u64, k.plant_count as u64, (k.fb_tiles_x * k.fb_tiles_y) as u64);
        let plant_bytes = std::mem::size_of::<GpuPlant>() as u64;
        let encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("aeolian vegetation readback") });
        let parts = read_back_blocking(device, queue, encoder, &[(&self.wind_cells, 0, 16 * n), (&self.plant_of_cell, 0, 4 * n), (&self.plants, 0, plant_bytes * plants), (&self.stats, (FB_FACTOR * 4) as u64, 4 * tiles)]);
        (bytemuck::pod_collect_to_vec(&parts[0]), bytemuck::pod_collect_to_vec(&parts[1]), bytemuck::pod_collect_to_vec(&parts[2]), bytemuck::pod_collect_to_vec(&parts[3]))
    }

    /// Replaces the settings of the running field (same grid, capacity and quantum: the
    /// plugin checks) without touching the bed, the grains or the counters. Vegetation must be
    /// baked again afterwards ([`Self::bake_vegetation`]).
    pub fn retune(&mut self, device: &RenderDevice, queue: &RenderQueue, setup: RunSetup) {
        if setup.kernel.group_count != self.setup.kernel.group_count {
            // The pending-cell masks are laid out by group: mark every cell pending once, so
            // ejecta asked for under the old grouping still launch (cells asking for none
            // are skipped).
            let n = self.setup.kernel.cell_count as usize;
            queue.write_buffer(&self.ejecta, (3 * n * 4) as u64, bytemuck::cast_slice(&vec![u32::MAX; (EJECTA_WORDS_PER_CELL - 3) * n]));
        }
        self.setup = setup;
        queue.write_buffer(&self.kernel_buf, 0, bytemuck::bytes_of(&self.setup.kernel));
        self.pipelines = self.shader.pipelines(device, Modes::of(&self.setup.kernel));
        // The new settings carry no plants until they are baked again.
        self.launch_watch = LaunchWatch::default();
        // A new repose angle may leave slopes too steep: open the collapse gate.
        self.mark_bed_active(queue);
        self.heights_dirty = true;
    }

    /// Something may change the bed from now on without a grain moving (an edit, a new repose
    /// angle, a moved trunk): opens the collapse gate (the shader's dirty flag, written before
    /// this frame's commands, which launches, deposits and collapse moves set on the GPU),
    /// which [`Self::idle_steps_quiet`] then waits to see shut again.
    fn mark_bed_active(&mut self, queue: &RenderQueue) {
        queue.write_buffer(&self.stats, (S_DIRTY * 4) as u64, bytemuck::bytes_of(&1u32));
        self.quiet.gate_opened(self.steps_recorded);
    }

    /// Whether `n` idle steps (no saltation) from now leave the render field as it is: they
    /// cannot change the bed — no collapse step among them, or the collapse gate seen shut in
    /// stats read back after the last thing that opened it (launches, deposits, edits, a retune,
    /// a plant change; shut means the last iteration moved nothing) — and the field was written
    /// after the bed last changed, `QUIET_AFTER_TAUS` × `FIELD_CHANGE_TAU_S` ago or more, so its
    /// recent-change channel has relaxed. Such steps skip `write_heights` and the copies.
    pub fn idle_steps_quiet(&self, n: u32) -> bool {
        let q = &self.quiet;
        let relaxed = q.changed_step.is_none_or(|c| self.field_written_step >= c && self.steps_recorded.saturating_sub(c) as f64 * self.setup.params.dt_s >= QUIET_AFTER_TAUS * FIELD_CHANGE_TAU_S);
        relaxed && (q.gate_shut() || !self.collapse_among(n))
    }

    /// Whether a collapse step lies among the next `n` steps.
    fn collapse_among(&self, n: u32) -> bool {
        let a = &self.setup.params.advanced;
        let interval = a.collapse_interval_steps.max(1) as u64;
        let to_next = interval - self.steps_recorded % interval; // steps up to and including it
        a.collapse_iterations > 0 && to_next <= n as u64
    }

    /// Records `n` simulation steps. `saltation` false skips entrain/advance/deposit (the
    /// caller knows no cell can entrain and nothing is airborne). With an armed
    /// [`PassProfiler`] the first steps of the frame (at most half) are recorded one compute
    /// pass per pass kind, each bracketed by timestamps, and the rest in one timed pass; every
    /// step without a profiler goes into one compute pass.
    pub fn record_steps(&mut self, encoder: &mut CommandEncoder, n: u32, saltation: bool) {
        if n == 0 {
            return;
        }
        // Saltation changes the bed (and opens the collapse gate); idle steps may change it
        // through a collapse step unless the gate is known to be shut; idle steps on a quiet
        // bed change nothing the render field shows.
        let end = self.steps_recorded + n as u64;
        if saltation {
            self.quiet.gate_opened(end);
            self.quiet.changed(end);
        } else if !self.quiet.gate_shut() && self.collapse_among(n) {
            self.quiet.changed(end);
        }
        self.heights_dirty |= saltation || !self.idle_steps_quiet(n);
        let mut profiled = 0;
        if let Some(p) = self.profiler.as_mut() {
            p.collect();
        }
        let armed = self.profiler.as_ref().is_some_and(|p| p.can_record());
        if let Some(prof) = self.profiler.as_mut().filter(|_| armed) {
            prof.begin_frame();
            // At most half the frame's steps (of two or more) are split and timed pass by
            // pass; the rest run as usual in one timed pass.
            while profiled < n.div_ceil(2) && prof.room_for_step() {
                for kind in StepPass::ALL {
                    if !Self::pass_runs(&self.setup, self.steps_recorded, kind, saltation) {
                        continue;
                    }
                    let writes = prof.next_pair(Some(kind));
                    let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor { label: Some(kind.name()), timestamp_writes: Some(writes) });
                    pass.set_bind_group(0, &self.main_group, &[]);
                    Self::dispatch_pass(&self.pipelines, &self.setup, &self.args_group, [&self.collapse_args, &self.list_args], &mut pass, kind);
                }
                self.steps_recorded += 1;
                profiled += 1;
            }
        }
        if profiled < n {
            // The rest of the frame's steps in one pass; when profiling, timed as a whole (the
            // steps as they run unprofiled: an idle field's batched `end_idle_steps` included).
            let writes = self.profiler.as_mut().filter(|_| armed).map(|p| p.next_pair(None));
            let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor { label: Some("aeolian steps"), timestamp_writes: writes });
            pass.set_bind_group(0, &self.main_group, &[]);
            let mut left = n - profiled;
            while left > 0 {
                if !saltation {
                    // Idle: the steps up to the next collapse step only end themselves, so one
                    // `end_idle_steps` dispatch ends them all (the same sequence of end-step bodies).
                    let interval = self.setup.params.advanced.collapse_interval_steps as u64;
                    let to_collapse = interval - self.steps_recorded % interval;
                    let run = (to_collapse - 1).min(left as u64).min(65_535) as u32; // workgroup-count limit
                    if run > 1 {
                        pass.set_pipeline(&self.pipelines.end_idle_steps);
                        pass.dispatch_workgroups(run, 1, 1);
                        self.steps_recorded += run as u64;
                        left -= run;
                        continue;
                    }
                }
                for kind in StepPass::ALL {
                    if Self::pass_runs(&self.setup, self.steps_recorded, kind, saltation) {
                        Self::dispatch_pass(&self.pipelines, &self.setup, &self.args_group, [&self.collapse_args, &self.list_args], &mut pass, kind);
                    }
                }
                self.steps_recorded += 1;
                left -= 1;
            }
        }
        if let Some(prof) = self.profiler.as_mut().filter(|_| armed) {
            prof.end_frame(encoder, profiled, n - profiled);
        }
    }

    /// Whether pass `kind` runs in the step after `steps_done` steps.
    fn pass_runs(setup: &RunSetup, steps_done: u64, kind: StepPass, saltation: bool) -> bool {
        let k = &setup.kernel;
        match kind {
            // Also without wind: launches the ejecta that grains still in flight ask for.
            StepPass::Entrain => saltation,
            StepPass::Advance | StepPass::Impact | StepPass::Deposit => saltation && k.capacity > 0,
            StepPass::Collapse => (steps_done + 1) % setup.params.advanced.collapse_interval_steps as u64 == 0 && setup.params.advanced.collapse_iterations > 0,
            StepPass::EndStep => true,
        }
    }

    /// The dispatches of one pass kind of one step.
    /// `args`: the indirect arguments of collapse and of advance/deposit.
    fn dispatch_pass(pipelines: &Pipelines, setup: &RunSetup, args_group: &BindGroup, args: [&Buffer; 2], pass: &mut ComputePass, kind: StepPass) {
        let [collapse_args, list_args] = args;
        let k = &setup.kernel;
        match kind {
            StepPass::Entrain => {
                // The incoming grains first, every group's: they copy grains in flight from
                // any group's slots, which this step's launches have not touched yet
                // (passes::entrain).
                if k.open_edges == 1 && k.inflow_per_step > 0.0 {
                    pass.set_pipeline(&pipelines.inflow);
                    let (x, y) = dispatch_size(k.group_count);
                    pass.dispatch_workgroups(x, y, 1);
                }
                pass.set_pipeline(&pipelines.entrain);
                let (x, y) = dispatch_size(k.group_count);
                pass.dispatch_workgroups(x, y, 1);
            }
            StepPass::Advance => {
                // Sized by the active list (grains in flight), not by the pool.
                pass.set_pipeline(&pipelines.size_advance);
                pass.set_bind_group(1, args_group, &[]);
                pass.dispatch_workgroups(1, 1, 1);
                pass.set_pipeline(&pipelines.advance);
                pass.dispatch_workgroups_indirect(list_args, 0);
            }
            StepPass::Impact => {
                // Sized by the grains advance found landing.
                pass.set_pipeline(&pipelines.size_impact);
                pass.set_bind_group(1, args_group, &[]);
                pass.dispatch_workgroups(1, 1, 1);
                pass.set_pipeline(&pipelines.impact);
                pass.dispatch_workgroups_indirect(list_args, 24);
            }
            StepPass::Deposit => {
                pass.set_pipeline(&pipelines.deposit);
                pass.dispatch_workgroups_indirect(list_args, 12);
            }
            StepPass::Collapse => {
                for _ in 0..setup.params.advanced.collapse_iterations {
                    pass.set_pipeline(&pipelines.collapse_gate);
                    pass.set_bind_group(1, args_group, &[]);
                    pass.dispatch_workgroups(1, 1, 1);
                    pass.set_pipeline(&pipelines.collapse_flux);
                    pass.dispatch_workgroups_indirect(collapse_args, 0);
                    pass.set_pipeline(&pipelines.collapse_apply);
                    pass.dispatch_workgroups_indirect(collapse_args, 0);
                }
                // The bed tiles' bounds tightened to the bed (launches lowered it since).
                if let Some(tiles) = bed_tile_count(k.width, k.height) {
                    pass.set_pipeline(&pipelines.bed_tiles_rebuild);
                    let (x, y) = dispatch_size(tiles);
                    pass.dispatch_workgroups(x, y, 1);
                }
            }
            StepPass::EndStep => {
                pass.set_pipeline(&pipelines.end_step);
                pass.dispatch_workgroups(1, 1, 1);
            }
        }
    }

    /// Turns per-pass GPU timing on (if the adapter has timestamp queries) or off. Returns
    /// whether it is on.
    pub fn set_profiling(&mut self, device: &RenderDevice, queue: &RenderQueue, on: bool) -> bool {
        if !on {
            self.profiler = None;
            return false;
        }
        if self.profiler.is_none() {
            self.profiler = PassProfiler::new(device, queue);
        }
        self.profiler.is_some()
    }

    /// Per-pass GPU times measured since profiling was turned on (None without a profiler).
    pub fn pass_times(&mut self) -> Option<PassTimes> {
        let p = self.profiler.as_mut()?;
        p.collect();
        Some(p.totals.clone())
    }

    /// Writes the render field ([`Self::field_texture`]) if the bed or the wind field changed
    /// since the last write (a paused or calm field costs nothing here). Returns whether it
    /// wrote.
    pub fn record_write_heights(&mut self, encoder: &mut CommandEncoder, queue: &RenderQueue) -> bool {
        if !self.heights_dirty {
            return false;
        }
        self.heights_dirty = false;
        let elapsed_s = (self.steps_recorded - self.field_written_step) as f64 * self.setup.params.dt_s;
        self.field_written_step = self.steps_recorded;
        let weight = 1.0 - (-elapsed_s / FIELD_CHANGE_TAU_S).exp();
        // One write per frame, applied at this frame's submission, before its commands.
        queue.write_buffer(&self.render_params, 0, bytemuck::bytes_of(&(weight as f32)));
        let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor { label: Some("aeolian render field"), timestamp_writes: None });
        pass.set_bind_group(0, &self.main_group, &[]);
        pass.set_pipeline(&self.pipelines.write_heights);
        let (x, y) = dispatch_size(self.setup.kernel.cell_count);
        pass.dispatch_workgroups(x, y, 1);
        true
    }

    /// Room in the edit list for one frame's sculpt entries and moves (one entry per cell).
    pub fn edit_capacity(&self) -> usize {
        self.setup.kernel.cell_count as usize
    }

    /// Applies this frame's bed edits before its steps: sculpt requests ((cell, quanta), one
    /// entry per cell, see `aeolian_model::sculpt::apply_sculpt`), then conserving moves
    /// (`aeolian_model::edit::apply_moves`: at most [`MAX_MOVES_PER_BATCH`], no shared source
    /// cells, sources and destinations within [`Self::edit_capacity`] with the sculpt
    /// entries; more is left out — the plugin defers it). What sculpting really added and
    /// removed lands in the stats ([`GpuStats::sculpt_added`], [`GpuStats::sculpt_removed`]),
    /// the quanta moved in [`GpuStats::edit_moved`].
    pub fn record_edits(&mut self, encoder: &mut CommandEncoder, queue: &RenderQueue, sculpt: &[(u32, i32)], moves: &[SandMove]) {
        let n = self.setup.kernel.cell_count as usize;
        let mut entries: Vec<[i32; 4]> = sculpt.iter().filter(|e| (e.0 as usize) < n).take(n).map(|&(c, d)| [c as i32, d, 0, 0]).collect();
        let ns = entries.len();
        let moves: Vec<&SandMove> = moves.iter().filter(|m| !m.is_empty()).take(MAX_MOVES_PER_BATCH).collect();
        let (mut sources, mut dests) = (Vec::new(), Vec::new());
        let mut weights = [0u32; MAX_MOVES_PER_BATCH];
        let mut used = ns;
        for (g, m) in moves.iter().enumerate() {
            if used + m.sources.len() + m.dests.len() > n {
                break;
            }
            used += m.sources.len() + m.dests.len();
            sources.extend(m.sources.iter().map(|&(c, want)| [c as i32, want.max(0), g as i32, 0]));
            let mut cum = 0u32;
            for &(c, w) in &m.dests {
                dests.push([c as i32, w as i32, cum as i32, g as i32]);
                cum += w;
            }
            weights[g] = cum;
        }
        let (nsrc, ndst) = (sources.len(), dests.len());
        entries.extend(sources);
        entries.extend(dests);
        if entries.is_empty() {
            return;
        }
        queue.write_buffer(&self.sculpt_list, 0, bytemuck::cast_slice(&entries));
        let counts = [ns as u32, nsrc as u32, ndst as u32];
        queue.write_buffer(&self.render_params, 4, bytemuck::cast_slice(&counts));
        if nsrc > 0 {
            let scratch: Vec<u32> = std::iter::repeat_n(0u32, MAX_MOVES_PER_BATCH).chain(weights).collect();
            queue.write_buffer(&self.stats, (S_EDIT_GIVEN * 4) as u64, bytemuck::cast_slice(&scratch));
        }
        self.heights_dirty = true;
        // An edit may leave slopes too steep: the collapse gate opens, as for a retune.
        self.mark_bed_active(queue);
        self.quiet.changed(self.steps_recorded);
        let mut pass = encoder.begin_compute_pass(&ComputePassDescriptor { label: Some("aeolian edits"), timestamp_writes: None });
        pass.set_bind_group(0, &self.main_group, &[]);
        for (pipeline, threads) in [(&self.pipelines.sculpt, ns), (&self.pipelines.edit_take, nsrc), (&self.pipelines.edit_give, ndst)] {
            if threads > 0 {
                pass.set_pipeline(pipeline);
                let (x, y) = dispatch_size(threads as u32);
                pass.dispatch_workgroups(x, y, 1);
            }
        }
    }

    /// Copies the render field into `target` (same size, [`FIELD_FORMAT`], `COPY_DST`).
    pub fn copy_field_to(&self, encoder: &mut CommandEncoder, target: &Texture) {
        let k = &self.setup.kernel;
        encoder.copy_texture_to_texture(
            self.field_texture.as_image_copy(),
            target.as_image_copy(),
            Extent3d { width: k.width, height: k.height, depth_or_array_layers: 1 },
        );
    }

    /// Copies the particle pool into `target` (at least [`Self::particle_bytes`] long).
    pub fn copy_particles_to(&self, encoder: &mut CommandEncoder, target: &Buffer) {
        encoder.copy_buffer_to_buffer(&self.particles, 0, target, 0, self.particle_bytes());
    }

    /// Size of the particle pool in bytes.
    pub fn particle_bytes(&self) -> u64 {
        particle_bytes(self.setup.kernel.capacity)
    }

    /// Copies the stats (and, with `heights`, the sand buffer) into staging buffers that are
    /// idle; a busy one is simply tried again next frame.
    pub fn record_readback(&mut self, encoder: &mut CommandEncoder, heights: bool) {
        if self.stats_staging.is_idle() {
            let head = (STATS_READBACK_WORDS * 4) as u64;
            encoder.copy_buffer_to_buffer(&self.stats, 0, &self.stats_staging.buffer, 0, head);
            let k = &self.setup.kernel;
            let tiles = ((k.fb_tiles_x * k.fb_tiles_y) as usize).clamp(1, FB_MAX_TILES);
            encoder.copy_buffer_to_buffer(&self.stats, (FB_RATIO * 4) as u64, &self.stats_staging.buffer, head, (tiles * FEEDBACK_BINS * 4) as u64);
            self.stats_copy_tiles = tiles;
            self.stats_staging.state.store(COPIED, Ordering::Release);
            self.stats_staging.step = self.steps_recorded;
        }
        if heights && self.sand_staging.is_idle() {
            encoder.copy_buffer_to_buffer(&self.sand, 0, &self.sand_staging.buffer, 0, self.sand_staging.size);
            self.sand_staging.state.store(COPIED, Ordering::Release);
            self.sand_staging.step = self.steps_recorded;
        }
    }

    /// Copies single cells of the bed (at most [`MAX_POINT_CELLS`], each 4 bytes, one copy
    /// command per run of neighbouring cells) into the point staging buffer, if it is idle.
    pub fn record_point_readback(&mut self, encoder: &mut CommandEncoder, cells: &[u32]) {
        let n = self.setup.kernel.cell_count;
        if cells.is_empty() || !self.point_staging.is_idle() {
            return;
        }
        let mut sorted: Vec<u32> = cells.iter().copied().filter(|&c| c < n).collect();
        sorted.sort_unstable();
        sorted.dedup();
        sorted.truncate(MAX_POINT_CELLS);
        let mut i = 0;
        while i < sorted.len() {
            let mut j = i + 1;
            while j < sorted.len() && sorted[j] == sorted[j - 1] + 1 {
                j += 1;
            }
            encoder.copy_buffer_to_buffer(&self.sand, sorted[i] as u64 * 4, &self.point_staging.buffer, i as u64 * 4, (j - i) as u64 * 4);
            i = j;
        }
        self.point_cells = sorted;
        self.point_staging.state.store(COPIED, Ordering::Release);
        self.point_staging.step = self.steps_recorded;
    }

    /// Copies the particle pool into its staging buffer (made now if there is none of the
    /// pool's size), if that is idle: for games that look at the grains in flight, and for
    /// the tests of passes that read the pool.
    pub fn record_particle_readback(&mut self, device: &RenderDevice, encoder: &mut CommandEncoder) {
        let bytes = self.particle_bytes();
        if self.particle_staging.as_ref().is_none_or(|s| s.size != bytes) {
            self.particle_staging = Some(Staging::new(device, "aeolian particle staging", bytes));
        }
        let Some(staging) = self.particle_staging.as_mut() else { return };
        if staging.is_idle() {
            encoder.copy_buffer_to_buffer(&self.particles, 0, &staging.buffer, 0, bytes);
            staging.state.store(COPIED, Ordering::Release);
            staging.step = self.steps_recorded;
        }
    }

    /// Whether this frame must run the saltation passes: while some cell can entrain (the wind
    /// above the threshold, and under plants some cell left a launch ratio: a cover that shuts
    /// every cell, as Demo 4's, leaves the field idle), while grains come in across an open
    /// edge, and while grains are in flight or their last impacts' ejecta wait for the next
    /// step's entrain (a live retune can drop the wind under the threshold with grains in the
    /// air; they must still land, and their ejecta launch as on the CPU). A field that never
    /// moves sand dispatches none. The CPU twin's rule is `passes::aerodynamic_attempts_matter`.
    pub fn saltation_needed(&self) -> bool {
        let k = &self.setup.kernel;
        let cells_can_launch = k.vegetation == 0 || !self.launch_watch.shut;
        passes::aerodynamic_attempts_matter(k, cells_can_launch) || k.inflow_per_step > 0.0 || self.in_motion_seen > 0
    }

    /// Notes what stats just read back say: the grains in motion (in flight, or ejecta asked
    /// for), whether the bed may still change, and whether the baked plants let a cell launch.
    pub fn saw_stats(&mut self, stats: &GpuStats) {
        self.in_motion_seen = stats.counters.airborne() + stats.counters.ejecta_pending();
        self.quiet.saw(stats);
        self.launch_watch.saw(stats);
    }

    /// Asks for the maps of copies submitted this frame (call after submission).
    pub fn request_maps(&self) {
        self.stats_staging.request_map();
        self.sand_staging.request_map();
        self.point_staging.request_map();
        if let Some(s) = self.particle_staging.as_ref() {
            s.request_map();
        }
        if let Some(p) = self.profiler.as_ref() {
            p.staging.request_map();
        }
    }
}

/// After the bed last changed, how many `FIELD_CHANGE_TAU_S` the render field keeps being
/// written while nothing moves: its recent-change channel then holds e⁻⁵ < 1 % of the change
/// (the terrain's fresh-deposit tint, ≤ 8 % of the luminance, by < 0.1 %).
pub const QUIET_AFTER_TAUS: f64 = 5.0;

/// What the CPU knows of whether the baked plants let any cell launch
/// ([`GpuSandEngine::saltation_needed`]): unknown (so assumed) until stats copied after the
/// bake's `tile_wind_factors` say none can.
#[derive(Clone, Copy, Debug, Default)]
struct LaunchWatch {
    /// Steps recorded when the plants were last baked (None: no plants).
    baked_step: Option<u64>,
    /// Stats taken after that bake say no cell can launch.
    shut: bool,
}

impl LaunchWatch {
    fn saw(&mut self, stats: &GpuStats) {
        // Copies taken after a frame's steps: one with more steps than the bake saw it
        // (a copy with as many may be from the frame before the bake).
        if self.baked_step.is_some_and(|b| stats.step > b) {
            self.shut = !stats.launch_possible;
        }
    }
}

/// What the CPU knows of whether the bed may still change ([`GpuSandEngine::idle_steps_quiet`]).
#[derive(Clone, Copy, Debug, Default)]
struct QuietWatch {
    /// Steps recorded when something last opened the collapse gate (set its dirty flag).
    gate_opened_step: u64,
    /// Steps recorded by which the bed last may have changed (None: never since creation).
    changed_step: Option<u64>,
    /// The step of the last stats read back and the gate's dirty flag in them (set by launches,
    /// deposits, edits and collapse moves; clear means the last collapse iteration moved
    /// nothing and nothing changed the bed since).
    seen: Option<(u64, bool)>,
    /// The collapse's moved-quanta counter in those stats.
    collapse_moved: u64,
}

impl QuietWatch {
    fn gate_opened(&mut self, step: u64) {
        self.gate_opened_step = self.gate_opened_step.max(step);
    }

    fn changed(&mut self, step: u64) {
        self.changed_step = Some(self.changed_step.map_or(step, |c| c.max(step)));
    }

    /// The gate is shut: stats taken after it last opened say so.
    fn gate_shut(&self) -> bool {
        self.seen.is_some_and(|(step, dirty)| !dirty && step >= self.gate_opened_step)
    }

    fn saw(&mut self, stats: &GpuStats) {
        if stats.counters.collapse_moved != self.collapse_moved {
            self.collapse_moved = stats.counters.collapse_moved;
            self.changed(stats.step);
        }
        self.seen = Some((stats.step, stats.bed_dirty));
    }
}

/// Decoded stats buffer.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpuStats {
    /// Event counters since the field started.
    pub counters: Counters,
    /// The GPU's own step word (wraps at 2³²).
    pub gpu_step: u32,
    /// Step count at which the copy was taken.
    pub step: u64,
    /// Fluid shear velocity at the bed under the wind feedback (u* without it), m s⁻¹.
    pub bed_shear_velocity_m_s: f32,
    /// Sand added and removed by sculpting since the field started, quanta.
    pub sculpt_added: u64,
    /// Sand removed by sculpting since the field started, quanta.
    pub sculpt_removed: u64,
    /// Sand moved by gameplay edits (craters, footprints, tracks) since the field started,
    /// quanta (moved, not added: the balance does not change).
    pub edit_moved: u64,
    /// The collapse gate's dirty flag: something changed the bed since the last collapse
    /// iteration (or that iteration moved sand).
    pub bed_dirty: bool,
    /// Some cell can launch grains aerodynamically under the baked plants (always true
    /// without plants): the GPU twin of `vegetation::WindField::can_launch`.
    pub launch_possible: bool,
}

/// The stats of a staging copy, or `None` if the bytes are too few to be one (data from the
/// GPU is never trusted to have its size).
pub fn decode_stats(bytes: &[u8], step: u64) -> Option<GpuStats> {
    if bytes.len() < STATS_READBACK_WORDS * 4 {
        return None;
    }
    let words: &[u32] = bytemuck::try_cast_slice(&bytes[..STATS_READBACK_WORDS * 4]).ok()?;
    let w64 = |i: usize| words[i] as u64 | (words[i + 1] as u64) << 32;
    Some(GpuStats {
        counters: Counters::from_gpu_words(words),
        gpu_step: words[S_STEP],
        step,
        bed_shear_velocity_m_s: f32::from_bits(words[S_BED_SHEAR]),
        sculpt_added: w64(S_SCULPT),
        sculpt_removed: w64(S_SCULPT + 2),
        edit_moved: w64(S_EDIT_MOVED),
        bed_dirty: words[S_DIRTY] != 0,
        launch_possible: words[S_LAUNCHABLE] != 0,
    })
}

/// The wind-speed ratio table of a staging copy: `tiles` × `FEEDBACK_BINS` ratios
/// (`feedback::FeedbackState::wind_ratio` layout), or `None` if the bytes are too few.
pub fn decode_wind_ratio(bytes: &[u8], tiles: usize) -> Option<Vec<f32>> {
    let start = STATS_READBACK_WORDS * 4;
    let end = start + tiles * FEEDBACK_BINS * 4;
    let words: &[u32] = bytemuck::try_cast_slice(bytes.get(start..end)?).ok()?;
    Some(words.iter().map(|w| f32::from_bits(*w)).collect())
}

/// The kernel's mode switches, compiled into the pipelines as WGSL `override` constants (the
/// same values as the kernel constants of those names). A CPU driver runs every branch of a
/// shader for all 8 lanes of a vector under a mask, so the code of unused modes (the other
/// splash rule and integrators, plants on a plant-free field) costs as much as the live
/// code; as constants, those branches fold away when the pipeline is built (measured on
/// lavapipe: advance −40 %, identical results). `LAUNCH_FULL` (a whole aerodynamic launch
/// per cell and step, hard inputs only) and `OPEN_EDGES` (which the inflow needs) fold
/// entrain's rarely taken loops away too (entrain −5 to −25 % on Demo 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Modes([u32; 10]);

impl Modes {
    /// The `override` names in `sand.wgsl`, in the order of the array.
    pub const NAMES: [&'static str; 10] = ["INTEGRATOR", "DRAG_LAW", "DRAG_TABLE", "SPLASH_MODEL", "VEGETATION", "FEEDBACK", "OPEN_EDGES", "FB_TILED", "MARCH_SHORTCUT", "LAUNCH_FULL"];

    /// The switches of a field's kernel constants.
    pub fn of(k: &KernelParams) -> Self {
        Self([k.integrator, k.drag_law, k.use_drag_table, k.splash_model, k.vegetation, k.feedback, k.open_edges, u32::from(k.fb_tiles_x * k.fb_tiles_y > 1), u32::from(MARCH_SHORTCUT.load(Ordering::Relaxed)), u32::from(k.launch_prob >= 1.0)])
    }
}

/// The shader module, its layouts, and the pipelines built so far, one set per [`Modes`]
/// (a field toggles at most a few: plants on/off, a live retune of the splash rule).
struct ShaderSet {
    module: ShaderModule,
    main_layout: PipelineLayout,
    gate_layout: PipelineLayout,
    built: Vec<(Modes, Pipelines)>,
}

impl ShaderSet {
    fn pipelines(&mut self, device: &RenderDevice, modes: Modes) -> Pipelines {
        if let Some((_, p)) = self.built.iter().find(|(m, _)| *m == modes) {
            return p.clone();
        }
        let constants: Vec<(&str, f64)> = Modes::NAMES.iter().zip(modes.0).map(|(n, v)| (*n, v as f64)).collect();
        let make = |entry: &'static str, layout: &PipelineLayout| {
            device.create_compute_pipeline(&RawComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(layout),
                module: &self.module,
                entry_point: Some(entry),
                // Keeps wgpu's zero-initialised workgroup memory (the per-workgroup sums).
                compilation_options: PipelineCompilationOptions { constants: &constants, ..Default::default() },
                cache: None,
            })
        };
        let (main, gate) = (&self.main_layout, &self.gate_layout);
        let p = Pipelines {
            inflow: make("inflow", main),
            entrain: make("entrain", main),
            advance: make("advance", main),
            deposit: make("deposit", main),
            size_advance: make("size_advance", gate),
            impact: make("impact", main),
            bed_tiles_rebuild: make("bed_tiles_rebuild", main),
            size_impact: make("size_impact", gate),
            collapse_gate: make("collapse_gate", gate),
            collapse_flux: make("collapse_flux", main),
            collapse_apply: make("collapse_apply", main),
            end_step: make("end_step", main),
            end_idle_steps: make("end_idle_steps", main),
            write_heights: make("write_heights", main),
            sculpt: make("sculpt", main),
            edit_take: make("edit_take", main),
            edit_give: make("edit_give", main),
            tile_wind_factors: make("tile_wind_factors", main),
        };
        self.built.push((modes, p.clone()));
        p
    }
}

/// The pass kinds of one step, in dispatch order (collapse runs every
/// `collapse_interval_steps`, all its iterations as one kind).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepPass {
    /// Launches and ejecta.
    Entrain,
    /// Flight up to the bed.
    Advance,
    /// The landings: rebound, rest, splash.
    Impact,
    /// Resting grains back into the bed.
    Deposit,
    /// Avalanching (all iterations).
    Collapse,
    /// Feedback and list bookkeeping.
    EndStep,
}

impl StepPass {
    /// Every pass, in dispatch order.
    pub const ALL: [StepPass; 6] = [StepPass::Entrain, StepPass::Advance, StepPass::Impact, StepPass::Deposit, StepPass::Collapse, StepPass::EndStep];

    /// Name for tables.
    pub fn name(self) -> &'static str {
        match self {
            StepPass::Entrain => "entrain",
            StepPass::Advance => "advance",
            StepPass::Impact => "impact",
            StepPass::Deposit => "deposit",
            StepPass::Collapse => "collapse",
            StepPass::EndStep => "end_step",
        }
    }
}

/// Accumulated GPU time per [`StepPass`] (indexed like [`StepPass::ALL`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PassTimes {
    /// GPU seconds per pass kind ([`StepPass::ALL`] order) over the sampled steps.
    pub seconds: [f64; StepPass::ALL.len()],
    /// Timed occurrences (one per step the pass ran in).
    pub count: [u64; StepPass::ALL.len()],
    /// Steps recorded with timestamps.
    pub steps: u64,
    /// GPU seconds of the rest of the profiled frames' steps, each frame's in one timed pass
    /// as they run without a profiler (an idle field's batched end steps included).
    pub batch_seconds: f64,
    /// Steps in [`Self::batch_seconds`].
    pub batch_steps: u64,
}

/// Timestamp queries around each pass of the first steps of a frame (adapter feature
/// `TIMESTAMP_QUERY`): one compute pass per pass kind with begin/end timestamps, resolved into
/// a buffer and read back through a [`Staging`] buffer a frame later. Splitting the step into
/// passes adds a little overhead, so the profiled steps are a sample, not the whole run.
pub struct PassProfiler {
    query_set: wgpu::QuerySet,
    resolve: Buffer,
    staging: Staging,
    period_ns: f64,
    /// Pass kind of each (begin, end) pair written this frame (`None`: the batch of the rest).
    pairs: Vec<Option<StepPass>>,
    /// Pairs waiting in the staging buffer, with their step counts (profiled, batched).
    in_flight: Vec<Option<StepPass>>,
    in_flight_steps: (u64, u64),
    /// What was measured so far.
    pub totals: PassTimes,
}

/// A timestamp query set of `pairs` (begin, end) pairs and the buffer it resolves into
/// (8 bytes a query, COPY_SRC for the readback). The adapter must have `TIMESTAMP_QUERY`.
pub(crate) fn timestamp_pairs(device: &RenderDevice, label: &'static str, pairs: u32) -> (wgpu::QuerySet, Buffer) {
    let query_set = device.wgpu_device().create_query_set(&wgpu::QuerySetDescriptor { label: Some(label), ty: wgpu::QueryType::Timestamp, count: 2 * pairs });
    let resolve = device.create_buffer(&BufferDescriptor { label: Some(label), size: 16 * pairs as u64, usage: BufferUsages::QUERY_RESOLVE | BufferUsages::COPY_SRC, mapped_at_creation: false });
    (query_set, resolve)
}

/// Seconds between the begin and end timestamps of pair `i` of the resolved `ts`.
pub(crate) fn pair_seconds(ts: &[u64], i: usize, period_ns: f64) -> f64 {
    ts[2 * i + 1].saturating_sub(ts[2 * i]) as f64 * period_ns * 1e-9
}

/// Query pairs per frame: room for 64 steps of all five kinds and the batch of the rest.
const PROFILE_PAIRS: u32 = 64 * 5 + 1;

impl PassProfiler {
    fn new(device: &RenderDevice, queue: &RenderQueue) -> Option<Self> {
        if !device.features().contains(WgpuFeatures::TIMESTAMP_QUERY) {
            return None;
        }
        let (query_set, resolve) = timestamp_pairs(device, "aeolian pass timestamps", PROFILE_PAIRS);
        let bytes = resolve.size();
        Some(Self { query_set, resolve, staging: Staging::new(device, "aeolian timestamp staging", bytes), period_ns: queue.get_timestamp_period() as f64, pairs: Vec::new(), in_flight: Vec::new(), in_flight_steps: (0, 0), totals: PassTimes::default() })
    }

    /// The previous frame's timestamps were read (or none are pending).
    fn can_record(&self) -> bool {
        self.staging.is_idle() && self.in_flight.is_empty()
    }

    fn begin_frame(&mut self) {
        self.pairs.clear();
    }

    fn room_for_step(&self) -> bool {
        // One pair stays free for the batch.
        self.pairs.len() + StepPass::ALL.len() < PROFILE_PAIRS as usize
    }

    fn next_pair(&mut self, kind: Option<StepPass>) -> ComputePassTimestampWrites<'_> {
        let i = self.pairs.len() as u32;
        self.pairs.push(kind);
        ComputePassTimestampWrites { query_set: &self.query_set, beginning_of_pass_write_index: Some(2 * i), end_of_pass_write_index: Some(2 * i + 1) }
    }

    fn end_frame(&mut self, encoder: &mut CommandEncoder, steps: u32, batched: u32) {
        if self.pairs.is_empty() {
            return;
        }
        let n = 2 * self.pairs.len() as u32;
        encoder.resolve_query_set(&self.query_set, 0..n, &self.resolve, 0);
        encoder.copy_buffer_to_buffer(&self.resolve, 0, &self.staging.buffer, 0, self.staging.size);
        self.staging.state.store(COPIED, Ordering::Release);
        self.in_flight = std::mem::take(&mut self.pairs);
        self.in_flight_steps = (steps as u64, batched as u64);
    }

    /// Adds the timestamps of the last profiled frame to the totals, once they are mapped.
    fn collect(&mut self) {
        let Some(bytes) = self.staging.take() else { return };
        let ts: &[u64] = bytemuck::cast_slice(&bytes);
        for (i, kind) in self.in_flight.iter().enumerate() {
            let dt = pair_seconds(ts, i, self.period_ns);
            match kind {
                Some(kind) => {
                    let j = StepPass::ALL.iter().position(|k| k == kind).unwrap_or(0);
                    self.totals.seconds[j] += dt;
                    self.totals.count[j] += 1;
                }
                None => self.totals.batch_seconds += dt,
            }
        }
        self.totals.steps += self.in_flight_steps.0;
        self.totals.batch_steps += self.in_flight_steps.1;
        self.in_flight.clear();
        self.in_flight_steps = (0, 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aeolian_model::{feedback, kernel, passes, physics, vegetation};

    fn shader_const(name: &str) -> f64 {
        crate::wgsl_consts::wgsl_const(SAND_WGSL, "sand.wgsl", name)
    }

    /// `sand.wgsl`'s copies of the model's constants and of this file's buffer layout are the
    /// Rust ones: a value edited on one side only would make a GPU pass drift from its CPU
    /// twin only where that constant matters (a march bound, the slope fit's spread floor), or
    /// read the wrong stats word.
    #[test]
    fn sand_shader_constants_match_the_model_and_the_layout() {
        let int = |name: &str, v: usize| assert_eq!(shader_const(name), v as f64, "{name}");
        let float = |name: &str, v: f32| assert_eq!(shader_const(name) as f32, v, "{name}");
        // Slot states and tags (passes.rs).
        for (name, v) in [("FREE", passes::FREE), ("AIRBORNE", passes::AIRBORNE), ("RESTING", passes::RESTING), ("ENTERING", passes::ENTERING), ("ENTERING_COPY", passes::ENTERING_COPY), ("INFLOW_DRAWS", passes::INFLOW_DRAWS), ("TAG_SKIP", passes::TAG_SKIP), ("TAG_BIRTH", passes::TAG_BIRTH), ("TAG_INFLOW", passes::TAG_INFLOW)] {
            int(name, v as usize);
        }
        // Counters and the stats layout.
        int("N_COUNTERS", passes::COUNTER_COUNT);
        assert!(SAND_WGSL.contains(&format!("select(i, i + {}u, i >= 17u)", passes::GPU_COUNTER_INDEX[17] - 17)), "counter_index: the open-edge pair's 64-bit index (passes::GPU_COUNTER_INDEX)");
        for (name, v) in [("S_STEP", S_STEP), ("S_DIRTY", S_DIRTY), ("S_GATE", S_GATE), ("S_BED_SHEAR", S_BED_SHEAR), ("S_LAUNCHABLE", S_LAUNCHABLE), ("S_EDIT_GIVEN", S_EDIT_GIVEN), ("S_EDIT_WEIGHT", S_EDIT_GIVEN + MAX_MOVES_PER_BATCH), ("C_EDIT_MOVED", S_EDIT_MOVED / 2), ("C_SCULPT_ADDED", S_SCULPT / 2), ("C_SCULPT_REMOVED", S_SCULPT / 2 + 1)] {
            int(name, v);
        }
        for (name, v) in [("FB_MAX_TILES", FB_MAX_TILES), ("S_FB", S_FB), ("FBW_DRAG", S_FB), ("FBW_TAU", S_FB + 64 * FB_MAX_TILES), ("FBW_RATIO", FB_RATIO), ("FBW_SHEAR", FB_SHEAR), ("FBW_FACTOR", FB_FACTOR), ("FB_BINS", FEEDBACK_BINS), ("WG", WG as usize)] {
            int(name, v);
        }
        assert_eq!(FB_MAX_TILES, feedback::MAX_TILES);
        // The model's constants.
        int("MAX_COLUMN_QUANTA", kernel::MAX_COLUMN_QUANTA as usize);
        float("FB_Z_MIN", kernel::FEEDBACK_Z_MIN_M);
        float("FB_RATIO", kernel::FEEDBACK_BIN_RATIO);
        float("KARMAN", physics::KARMAN as f32);
        int("CELL_TRUNK", vegetation::CELL_TRUNK as usize);
        int("COLLAPSE_W_AXIS", kernel::COLLAPSE_W_AXIS as usize);
        int("COLLAPSE_W_DIAG", kernel::COLLAPSE_W_DIAG as usize);
        int("COLLAPSE_DEN", kernel::COLLAPSE_DEN as usize);
        int("DRAG_TABLE_LEN", kernel::DRAG_TABLE_LEN);
        float("DRAG_TABLE_DRE", kernel::DRAG_TABLE_DRE);
        float("MARCH_SLOPE_BOUND", passes::MARCH_SLOPE_BOUND);
        int("MARCH_MAX_SAMPLES", passes::MARCH_MAX_SAMPLES as usize);
        float("IMPACT_POINT_UNITS", passes::IMPACT_POINT_UNITS);
        int("SLOPE_WINDOW_MAX_CELLS", passes::SLOPE_WINDOW_MAX_CELLS);
        float("SLOPE_MIN_SPREAD", passes::SLOPE_MIN_SPREAD);
        float("REBOUND_E0", passes::REBOUND_E[0]);
        float("REBOUND_E1", passes::REBOUND_E[1]);
        float("REBOUND_EZ0", passes::REBOUND_EZ[0]);
        float("REBOUND_EZ1", passes::REBOUND_EZ[1]);
    }
}
