//! GPU benchmark on whatever Vulkan adapter is present (lavapipe on CPU-only machines).
//! `cargo run --release --example bench_gpu [-- --quick] [--scene PATH] [--steps SPIN,STEPS] [--saltation-only] [--anchor-grains N]`
//!
//! On the fixed benchmark scene `assets/scenes/bench_demo1_1cm.ron` (Demo 1 as of issue 11;
//! `--scene` times another scene instead, e.g. a demo as it ships):
//! - anchor: a bare drag-and-gravity kernel (one dispatch per step, one thread per grain,
//!   log wind, Cheng-free quadratic drag, floor bounce) on the same adapter, in this run;
//! - saltation in steady state: particle-steps/s, ms per step, and GPU time per pass from
//!   timestamp queries (where the adapter has them);
//! - cost against the airborne count (three pool sizes) and an idle field (u* below threshold);
//! - collapse: an over-steep random bed, u* = 0 → cell-updates/s;
//! - the wind bake (`wind_bake.wgsl`) of 10, 100, 1 000 tussocks and trunks on the scene's
//!   grid at u* = 0.5 m/s: a full bake and re-bakes after one plant moved or was added, wall time from
//!   submission to the device going idle (uploads and the readback included; again without
//!   the readback, the re-bake split into its CPU part and the device's), best of 5; and what dragging one
//!   of 1 000 plants costs a frame of the app (the render world's GPU re-bake in the frame, the
//!   main world's CPU copy on its worker thread). `--bake` runs only these.
//!
//! `--steps SPIN,STEPS` sets the spin-up and timed step counts (default 1000,1000; `--quick`
//! 400,200), `--saltation-only` stops after the steady-state saltation and its passes (for
//! large scenes such as `assets/scenes/bench_gpu_1024.ron` on a real GPU, see
//! `scripts/device_check.sh`), `--anchor-grains N` the anchor's grain count (default 24 576).
//!
//! Timings, not tests: nothing here passes or fails.

use aeolian_model::{rng, SandBed, SandParams, Scene};
use bevy::prelude::*;
use bevy::render::render_resource::*;
use bevy::render::renderer::{RenderAdapterInfo, RenderDevice, RenderQueue};
use bevy_aeolian::gpu::{PassTimes, StepPass};
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::{SandField, SandPassProfile};
use std::time::Instant;

const SCENE: &str = "assets/scenes/bench_demo1_1cm.ron";

fn main() -> Result<(), String> {
    let quick = std::env::args().any(|a| a == "--quick");
    let args: Vec<String> = std::env::args().collect();
    let scene_path = args.iter().position(|a| a == "--scene").and_then(|i| args.get(i + 1)).map_or(SCENE, |s| s.as_str());
    println!("scene: {scene_path}");
    let scene = Scene::load(std::path::Path::new(scene_path)).map_err(|e| e.to_string())?;
    let bed = scene.build_bed(std::path::Path::new(scene_path).parent().unwrap_or(std::path::Path::new("."))).map_err(|e| e.to_string())?;
    let (mut spin, mut steps) = if quick { (400, 200) } else { (1000, 1000) };
    if let Some(v) = args.iter().position(|a| a == "--steps").and_then(|i| args.get(i + 1)) {
        let bad = || format!("--steps takes SPIN,STEPS (two whole numbers ≥ 1), got {v:?}");
        let (a, b) = v.split_once(',').ok_or_else(bad)?;
        (spin, steps) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
        if spin == 0 || steps == 0 {
            return Err(bad());
        }
    }
    let saltation_only = args.iter().any(|a| a == "--saltation-only");

    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 100, log: false, ..Default::default() })?;
    println!("adapter: {}", app.world().get_resource::<RenderAdapterInfo>().map(|a| a.0.name.clone()).unwrap_or_default());
    // The anchor's grain count: 24 576 by default (the bench scene's steady airborne count);
    // at most 65 535 workgroups of 64 (one dispatch dimension).
    let anchor_grains = match args.iter().position(|a| a == "--anchor-grains").and_then(|i| args.get(i + 1)) {
        Some(v) => v.parse::<u32>().ok().filter(|&n| n >= 1).ok_or_else(|| format!("--anchor-grains takes a whole number ≥ 1, got {v:?}"))?.min(65_535 * 64),
        None => 24_576,
    };
    let anchor = bare_kernel_rate(&app, anchor_grains, if quick { 200 } else { 1000 });
    if std::env::args().any(|a| a == "--bake") {
        wind_bake_times(&app, &scene);
        return drag_cost(&mut app, &scene, &bed);
    }
    println!("anchor: bare drag-and-gravity kernel, {anchor_grains} grains, one dispatch per step → {:.2} M particle-steps/s", anchor / 1e6);

    // Saltation in steady state on the benchmark scene.
    let mut p = scene.params();
    p.advanced.collapse_interval_steps = 1_000_000;
    let r = saltation(&mut app, &p, &bed, spin, steps, true)?;
    println!("saltation: {} steps, {:.0} grains in flight, {:.2} M particle-steps/s ({:.0} % of the anchor), {:.2} ms per step",
        steps, r.airborne, r.rate / 1e6, 100.0 * r.rate / anchor, r.ms_per_step);
    print_passes(&r.times);
    if saltation_only {
        return Ok(());
    }

    // Cost against the airborne count: the scene's pool (steady state under it), then pools
    // of a quarter, an eighth and a sixteenth of it, which cap the airborne count (the
    // launches they refuse are counted as throttled).
    for frac in [1.0, 0.25, 0.125, 0.0625] {
        let mut q = p.clone();
        q.max_particles = (p.max_particles as f64 * frac) as u32;
        let r = saltation(&mut app, &q, &bed, spin, steps / 2, true)?;
        let per_step = |kind: StepPass| r.times.as_ref().map_or(f64::NAN, |t| {
            let i = StepPass::ALL.iter().position(|k| *k == kind).unwrap_or(0);
            t.seconds[i] * 1e3 / t.steps.max(1) as f64
        });
        let grains = per_step(StepPass::Advance) + per_step(StepPass::Impact) + per_step(StepPass::Deposit);
        println!(
            "pool {:6}: {:7.0} airborne, {:6.2} ms per step (wall); advance + impact + deposit {:.2} ms = {:.3} µs per airborne grain-step; entrain {:.2} ms",
            q.max_particles, r.airborne, r.ms_per_step, grains, grains * 1e3 / r.airborne.max(1.0), per_step(StepPass::Entrain)
        );
    }

    // An idle field: u* below the fluid threshold, nothing flies.
    let mut q = p.clone();
    q.friction_velocity_m_s = 0.1;
    // Spun up past the engine's quiet watch (`gpu::QUIET_AFTER_TAUS` relaxation times of the
    // render field's change channel after the start's collapse): what a field that stays
    // calm costs, not its first seconds.
    let quiet_steps = (bevy_aeolian::gpu::QUIET_AFTER_TAUS * bevy_aeolian::gpu::FIELD_CHANGE_TAU_S / q.dt_s).ceil() as u64 + 500;
    let idle = saltation(&mut app, &q, &bed, quiet_steps, steps.max(1000), true)?;
    println!("idle (u* = 0.1 m/s < u*t): {:.3} ms per step (wall) = {:.2} % of the active field's", idle.ms_per_step, 100.0 * idle.ms_per_step / r.ms_per_step);
    // The field's own GPU work: each profiled frame's steps after the sampled ones run in one
    // timed pass, as they do unprofiled (an idle field's batched end steps).
    let batch = |s: &Saltation| s.times.as_ref().filter(|t| t.batch_steps > 0).map(|t| t.batch_seconds * 1e3 / t.batch_steps as f64);
    if let (Some(a), Some(i)) = (batch(&r), batch(&idle)) {
        println!("  GPU time of the field's steps (timestamps, unsplit): active {a:.4} ms, idle {i:.5} ms per step = {:.3} %", 100.0 * i / a);
    }
    // What a frame costs with no field at all: the app's own update, extraction and
    // submission, which an idle field's wall time above includes.
    if let Some(e) = headless::field_entity(&app) {
        app.world_mut().despawn(e);
    }
    for _ in 0..5 {
        headless::frame(&mut app);
    }
    let frames = 50;
    let t = Instant::now();
    for _ in 0..frames {
        headless::frame(&mut app);
    }
    let empty_ms = t.elapsed().as_secs_f64() * 1e3 / frames as f64;
    println!("  a frame without any field: {empty_ms:.2} ms; the idle field's frame of 100 steps: {:.2} ms", idle.ms_per_step * 100.0);

    // Collapse.
    let mut q = scene.params();
    q.friction_velocity_m_s = 0.0;
    q.advanced.collapse_interval_steps = 1;
    q.advanced.collapse_iterations = 1;
    let mut rough = SandBed::uniform(q.width, q.height, 0);
    for (i, s) in rough.sand_q.iter_mut().enumerate() {
        *s = (rng::hash4(5, i as u32, 0, 0) % 2_000_000) as i32;
    }
    headless::start(&mut app, SandField { params: q.clone(), initial_bed: rough });
    headless::run_steps(&mut app, 50, |_| {})?;
    let it0 = headless::stats(&app).stats.counters.collapse_iterations;
    let t = Instant::now();
    headless::run_steps(&mut app, if quick { 100 } else { 500 }, |_| {})?;
    let s = t.elapsed().as_secs_f64();
    let iters = headless::stats(&app).stats.counters.collapse_iterations - it0;
    println!("collapse: {iters} iterations over {} cells in {s:.2} s → {:.1} M cell-updates/s", q.cell_count(), iters as f64 * q.cell_count() as f64 / s / 1e6);
    wind_bake_times(&app, &scene);
    drag_cost(&mut app, &scene, &bed)
}

struct Saltation {
    rate: f64,
    ms_per_step: f64,
    airborne: f64,
    times: Option<PassTimes>,
}

/// Starts `p` on `bed`, spins up, then times `steps` steps (wall clock, the headless frame
/// waits for the device) and, with `profile`, samples GPU time per pass.
fn saltation(app: &mut App, p: &SandParams, bed: &SandBed, spin: u64, steps: u64, profile: bool) -> Result<Saltation, String> {
    headless::start(app, SandField { params: p.clone(), initial_bed: bed.clone() });
    headless::run_steps(app, spin, |_| {})?;
    let c0 = headless::stats(app).stats.counters;
    let t = Instant::now();
    headless::run_steps(app, steps, |_| {})?;
    let s = t.elapsed().as_secs_f64();
    let c1 = headless::stats(app).stats.counters;
    let ps = (c1.particle_steps - c0.particle_steps) as f64;
    let mut times = None;
    if profile {
        headless::field_component_mut::<SandPassProfile>(app).expect("a sand field").enabled = true;
        headless::run_steps(app, 200, |_| {})?;
        for _ in 0..4 {
            headless::frame(app);
        }
        let prof = headless::field_component::<SandPassProfile>(app).expect("a sand field").clone();
        times = if prof.supported == Some(true) { Some(prof.times) } else { None };
        if times.is_none() {
            println!("  (no timestamp queries on this adapter: per-pass times not measured)");
        }
        headless::field_component_mut::<SandPassProfile>(app).expect("a sand field").enabled = false;
    }
    Ok(Saltation { rate: ps / s, ms_per_step: s * 1e3 / steps as f64, airborne: ps / steps as f64, times })
}

fn print_passes(times: &Option<PassTimes>) {
    let Some(t) = times else { return };
    let total: f64 = t.seconds.iter().sum();
    println!("  GPU time per step by pass (timestamps, {} steps sampled, each pass its own compute pass):", t.steps);
    for (i, kind) in StepPass::ALL.iter().enumerate() {
        if t.count[i] > 0 {
            println!("    {:9} {:8.3} ms per step  ({:4.1} %)", kind.name(), t.seconds[i] * 1e3 / t.steps.max(1) as f64, 100.0 * t.seconds[i] / total.max(1e-12));
        }
    }
    println!("    {:9} {:8.3} ms per step", "sum", total * 1e3 / t.steps.max(1) as f64);
}

/// The anchor: the least a saltation step can cost on this adapter. One thread per grain
/// reads its 32-byte slot, takes one exponential drag step in a log wind with gravity,
/// bounces off z = 0, and writes the slot back; one dispatch per step.
const BARE_WGSL: &str = r#"
struct P { pos: vec3<f32>, flags: u32, vel: vec3<f32>, key: u32 }
@group(0) @binding(0) var<storage, read_write> parts: array<P>;
@compute @workgroup_size(64)
fn bare(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= arrayLength(&parts)) { return; }
    var q = parts[i];
    let dt = 0.005;
    let z = max(q.pos.z, 1e-5);
    let u = vec3<f32>(0.5 * log(z / 5e-6), 0.0, 0.0);
    let rel = u - q.vel;
    let rate = 0.05 * length(rel) + 10.0;
    let e = exp(-rate * dt);
    q.vel = q.vel * e + u * (1.0 - e) + vec3<f32>(0.0, 0.0, -9.81 * dt);
    q.pos = q.pos + q.vel * dt;
    if (q.pos.z < 0.0) { q.pos.z = -q.pos.z; q.vel.z = abs(q.vel.z) * 0.8 + 0.3; }
    parts[i] = q;
}
"#;

/// The field the vegetation benchmarks run on, and its extent (m): the scene's cells at
/// u* = 0.5 m/s, each 1 cm. The cover (plants 0.1 m tall, 0.08 m across) is
/// bench_vegetation's, made for 1 cm cells, so a 1.25 mm ripple scene does not crowd 1 000
/// plants into 0.3 m (its bake passes timed 0.01–0.06 ms there: not the benchmark) and a
/// 256² grid stays issue 13's benchmark.
fn vegetation_bench_params(scene: &Scene) -> (SandParams, f64, f64) {
    let mut p = scene.params();
    p.friction_velocity_m_s = 0.5;
    // `--wind DEG`: the bake's wind direction (the scene's by default; an oblique wind fills
    // less of each wake's box, which the splat's row spans skip).
    let args: Vec<String> = std::env::args().collect();
    if let Some(v) = args.iter().position(|a| a == "--wind").and_then(|i| args.get(i + 1)) {
        match v.parse::<f64>() {
            Ok(d) if d.is_finite() => p.wind_direction_deg = d,
            _ => println!("--wind takes a direction in degrees, got {v:?}: the scene's is kept"),
        }
    }
    println!("vegetation benchmarks: wind {}°", p.wind_direction_deg);
    if p.cell_size_m != 0.01 {
        println!("vegetation benchmarks: the scene's {:.2} mm cells replaced by 1 cm (the benchmark cover's)", p.cell_size_m * 1e3);
        p.cell_size_m = 0.01;
    }
    let (lx, ly) = (p.width as f64 * p.cell_size_m, p.height as f64 * p.cell_size_m);
    (p, lx, ly)
}

/// The GPU wind bake's wall time: full bakes and one-plant re-bakes (bench_vegetation's plants).
fn wind_bake_times(app: &App, scene: &Scene) {
    use aeolian_model::vegetation::benchmark_cover;
    use bevy_aeolian::wind_bake::{bake_blocking, BakePass, GpuWindBaker};
    let device = app.world().resource::<RenderDevice>();
    let queue = app.world().resource::<RenderQueue>();
    let (p, lx, ly) = vegetation_bench_params(scene);
    println!("wind bake on {}×{} cells ({lx:.2} × {ly:.2} m), wall ms from submission to idle, best of 5:", p.width, p.height);
    for n in [10usize, 100, 1000] {
        let plants = benchmark_cover(n, lx, ly);
        let mut baker = GpuWindBaker::new(device, p.cell_count() as u32);
        bake_blocking(&mut baker, device, queue, &p, &plants);
        let (mut full_ms, mut move_ms, mut finished) = (f64::MAX, f64::MAX, 0);
        let mut moved = plants.clone();
        for rep in 0..5 {
            let mut fresh = GpuWindBaker::new(device, p.cell_count() as u32);
            let t = Instant::now();
            let (_, stats) = bake_blocking(&mut fresh, device, queue, &p, &plants);
            full_ms = full_ms.min(t.elapsed().as_secs_f64() * 1e3);
            assert!(stats.full);
            moved[n / 2].position_m.0 += 0.013 * (rep as f64 + 1.0);
            let t = Instant::now();
            let (_, stats) = bake_blocking(&mut baker, device, queue, &p, &moved);
            move_ms = move_ms.min(t.elapsed().as_secs_f64() * 1e3);
            assert!(n == 1 || !stats.full);
            finished = stats.cells_finished;
        }
        println!("  {n:5} plants: full bake {full_ms:.2} ms, one plant moved {move_ms:.2} ms (its finish: {finished} of {} cells)", p.cell_count());
        // The same re-bake without the readback (as the engine would use it): the CPU's part
        // (inputs, diff, uploads, recording) and submission to idle.
        let (mut record_ms, mut device_ms, mut full_device_ms) = (f64::MAX, f64::MAX, f64::MAX);
        for rep in 0..5 {
            moved[n / 2].position_m.1 += 0.011 * (rep as f64 + 1.0);
            let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("bench bake") });
            let t = Instant::now();
            let (_, stats) = baker.bake(device, queue, &mut encoder, &p, &moved);
            record_ms = record_ms.min(t.elapsed().as_secs_f64() * 1e3);
            assert!(n == 1 || !stats.full);
            let t = Instant::now();
            queue.submit([encoder.finish()]);
            let _ = device.poll(PollType::wait_indefinitely());
            device_ms = device_ms.min(t.elapsed().as_secs_f64() * 1e3);
            let mut fresh = GpuWindBaker::new(device, p.cell_count() as u32);
            let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("bench bake") });
            let t = Instant::now();
            fresh.bake(device, queue, &mut encoder, &p, &moved);
            queue.submit([encoder.finish()]);
            let _ = device.poll(PollType::wait_indefinitely());
            full_device_ms = full_device_ms.min(t.elapsed().as_secs_f64() * 1e3);
        }
        println!("         without the readback: full bake {full_device_ms:.2} ms; one plant moved {:.2} ms = CPU {record_ms:.2} (inputs, diff, uploads, recording) + device {device_ms:.2}", record_ms + device_ms);
        // Where the device time goes: each pass in a compute pass of its own, bracketed by
        // timestamps (lavapipe has them), best of 5 per pass.
        let timed = |b: &mut GpuWindBaker, plants: &[aeolian_model::PlantSpec], best: &mut [f64; 4], full: bool| {
            let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("bench bake") });
            let (_, stats) = b.bake(device, queue, &mut encoder, &p, plants);
            assert_eq!(stats.full, full || n == 1);
            queue.submit([encoder.finish()]);
            let _ = device.poll(PollType::wait_indefinitely());
            let times = b.read_pass_times_blocking(device, queue).expect("timing is on");
            for (x, t) in best.iter_mut().zip(times) {
                *x = x.min(t.unwrap_or(0.0) * 1e3);
            }
        };
        if baker.time_passes(device, queue, true) {
            let (mut full_pass, mut moved_pass) = ([f64::MAX; 4], [f64::MAX; 4]);
            for rep in 0..5 {
                moved[n / 2].position_m.0 -= 0.007 * (rep as f64 + 1.0);
                timed(&mut baker, &moved, &mut moved_pass, false);
                let mut fresh = GpuWindBaker::new(device, p.cell_count() as u32);
                fresh.time_passes(device, queue, true);
                timed(&mut fresh, &moved, &mut full_pass, true);
            }
            let show = |t: [f64; 4]| BakePass::ALL.iter().zip(t).map(|(p, ms)| format!("{} {ms:.2}", p.name())).collect::<Vec<_>>().join(", ");
            println!("         GPU time by pass (timestamps, best of 5, ms): full bake: {}; one plant moved: {}", show(full_pass), show(moved_pass));
            baker.time_passes(device, queue, false);
        }
        // One plant added (as the editor places one): the mean height, and with it the cover
        // window, changes, so the cover nodes are summed afresh; the wakes take the one plant.
        // (A plant of the cover's height keeps the mean, bar rounding; a taller one moves it.)
        let mut add_ms = [f64::MAX; 2];
        for rep in 0..5 {
            for (k, scale) in [1.0, 1.5].into_iter().enumerate() {
                let mut more = moved.clone();
                more.push(aeolian_model::PlantSpec { position_m: (0.1 + 0.2 * rep as f64, 0.3), height_m: scale * moved[0].height_m, ..moved[0].clone() });
                bake_blocking(&mut baker, device, queue, &p, &moved);
                let t = Instant::now();
                let (_, stats) = bake_blocking(&mut baker, device, queue, &p, &more);
                add_ms[k] = add_ms[k].min(t.elapsed().as_secs_f64() * 1e3);
                assert!(!stats.full && stats.plants_splatted == 1);
            }
        }
        println!("         one plant added (readback included): of the cover's height {:.2} ms, 1.5× taller (a new cover window) {:.2} ms", add_ms[0], add_ms[1]);
    }
}

/// What dragging a plant costs the app (the render world re-bakes on the GPU in the frame;
/// the main world's CPU copy is baked on a worker thread): frames with one of 1 000 plants
/// moved each frame against frames with none moved, and the worker's bakes meanwhile.
fn drag_cost(app: &mut App, scene: &Scene, bed: &SandBed) -> Result<(), String> {
    use aeolian_model::vegetation::benchmark_cover;
    use bevy_aeolian::plugin::{Plant, SandVegetation};
    let (p, lx, ly) = vegetation_bench_params(scene);
    let plants = benchmark_cover(1000, lx, ly);
    headless::spawn_plants(app, &plants);
    headless::start(app, SandField { params: p, initial_bed: bed.clone() });
    headless::run_steps(app, 200, |_| {})?;
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    let mut plant_query = app.world_mut().query_filtered::<&mut Transform, With<Plant>>();
    let frames = 20;
    // (ms per frame, CPU copies landed, their mean wall ms on the worker, plants they splatted)
    let mut time_frames = |app: &mut App, drag: bool| -> (f64, u32, f64, f64) {
        let (mut total, mut landed, mut bake, mut splatted) = (0.0, 0, 0.0, 0.0);
        let mut seen = headless::field_component::<SandVegetation>(app).map_or(0, |v| v.field_generation);
        for f in 0..frames {
            if drag {
                if let Some(mut t) = plant_query.iter_mut(app.world_mut()).next() {
                    t.translation.x += if f % 2 == 0 { 0.013 } else { -0.011 };
                }
            }
            let t = Instant::now();
            headless::frame(app);
            total += t.elapsed().as_secs_f64();
            if let Some(v) = headless::field_component::<SandVegetation>(app).filter(|v| v.field_generation != seen) {
                seen = v.field_generation;
                landed += 1;
                bake += v.bake_seconds;
                splatted += v.bake_stats.plants_splatted as f64;
            }
        }
        let per = |x: f64| if landed > 0 { x / landed as f64 } else { 0.0 };
        (total * 1e3 / frames as f64, landed, per(bake) * 1e3, per(splatted))
    };
    let (still, ..) = time_frames(app, false);
    let (dragged, landed, bake, splatted) = time_frames(app, true);
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    println!("dragging one of 1 000 plants (GPU re-bake in the frame): {dragged:.1} ms per frame against {still:.1} ms with none moved (+{:.1} ms); the main world's CPU copy landed {landed} times in {frames} frames, {bake:.1} ms each on its worker thread ({splatted:.0} plants splatted)", dragged - still);
    Ok(())
}

fn bare_kernel_rate(app: &App, grains: u32, steps: u32) -> f64 {
    let device = app.world().resource::<RenderDevice>();
    let queue = app.world().resource::<RenderQueue>();
    let init: Vec<[f32; 8]> = (0..grains).map(|i| [i as f32 * 1e-3, 0.0, 0.01, 0.0, 1.0, 0.0, 0.5, 0.0]).collect();
    let buf = device.create_buffer_with_data(&BufferInitDescriptor { label: Some("bare grains"), contents: bytemuck::cast_slice(&init), usage: BufferUsages::STORAGE });
    let module = device.create_and_validate_shader_module(ShaderModuleDescriptor { label: Some("bare"), source: ShaderSource::Wgsl(BARE_WGSL.into()) });
    let entry = BindGroupLayoutEntry { binding: 0, visibility: ShaderStages::COMPUTE, ty: BindingType::Buffer { ty: BufferBindingType::Storage { read_only: false }, has_dynamic_offset: false, min_binding_size: None }, count: None };
    let layout = device.create_bind_group_layout("bare layout", &[entry]);
    let group = device.create_bind_group("bare group", &layout, &[BindGroupEntry { binding: 0, resource: buf.as_entire_binding() }]);
    let pl = device.create_pipeline_layout(&PipelineLayoutDescriptor { label: Some("bare"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
    let pipeline = device.create_compute_pipeline(&RawComputePipelineDescriptor { label: Some("bare"), layout: Some(&pl), module: &module, entry_point: Some("bare"), compilation_options: PipelineCompilationOptions::default(), cache: None });
    let run = |n: u32| {
        let mut enc = device.create_command_encoder(&CommandEncoderDescriptor { label: Some("bare") });
        {
            let mut pass = enc.begin_compute_pass(&ComputePassDescriptor { label: Some("bare"), timestamp_writes: None });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &group, &[]);
            for _ in 0..n {
                pass.dispatch_workgroups(grains.div_ceil(64), 1, 1);
            }
        }
        queue.submit([enc.finish()]);
        let _ = device.poll(PollType::wait_indefinitely());
    };
    run(20);
    let t = Instant::now();
    run(steps);
    grains as f64 * steps as f64 / t.elapsed().as_secs_f64()
}
