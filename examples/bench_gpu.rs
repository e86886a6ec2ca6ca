//! GPU pass benchmark on whatever Vulkan adapter is present (lavapipe on CPU-only machines).
//! `cargo run --release --example bench_gpu`
//!
//! - collapse: an over-steep random bed, u* = 0, one collapse iteration per step → cell-updates/s
//! - saltation: Demo 1 after a spin-up, collapse off → particle-steps/s (entrain+advance+deposit)

use aeolian_model::{rng, SandBed, Scene};
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::SandField;
use std::time::Instant;

fn main() -> Result<(), String> {
    let scene = Scene::load(std::path::Path::new("assets/scenes/demo1_ripples.ron")).map_err(|e| e.to_string())?;

    // Collapse.
    let mut p = scene.params();
    p.friction_velocity_m_s = 0.0;
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 1;
    let mut bed = SandBed::uniform(p.width, p.height, 0);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        *s = (rng::hash4(5, i as u32, 0, 0) % 2_000_000) as i32;
    }
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 50, log: false, ..Default::default() })?;
    headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed });
    headless::run_steps(&mut app, 50, |_| {})?; // warm-up
    let it0 = headless::stats(&app).stats.counters.collapse_iterations;
    let t = Instant::now();
    headless::run_steps(&mut app, 500, |_| {})?;
    let s = t.elapsed().as_secs_f64();
    let iters = headless::stats(&app).stats.counters.collapse_iterations - it0;
    println!("adapter: {}", headless::stats(&app).adapter);
    println!("collapse: {iters} iterations over {} cells in {s:.2} s → {:.1} M cell-updates/s", p.cell_count(), iters as f64 * p.cell_count() as f64 / s / 1e6);

    // Saltation.
    let mut p = scene.params();
    p.advanced.collapse_interval_steps = 1_000_000;
    let bed = scene.build_bed(std::path::Path::new("assets/scenes")).map_err(|e| e.to_string())?;
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 100, log: false, ..Default::default() })?;
    headless::start(&mut app, SandField { params: p, initial_bed: bed });
    headless::run_steps(&mut app, 1000, |_| {})?; // 5 s spin-up
    let c0 = headless::stats(&app).stats.counters;
    let t = Instant::now();
    let steps = 1000;
    headless::run_steps(&mut app, steps, |_| {})?;
    let s = t.elapsed().as_secs_f64();
    let c1 = headless::stats(&app).stats.counters;
    let ps = c1.particle_steps - c0.particle_steps;
    println!("saltation: {steps} steps, {} particle-steps ({} per step) in {s:.2} s → {:.2} M particle-steps/s, {:.1} ms per step",
        ps, ps / steps, ps as f64 / s / 1e6, s / steps as f64 * 1e3);
    Ok(())
}
