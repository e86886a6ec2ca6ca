//! CPU pass benchmark: times each CPU twin on a Demo-1-like state.
//! `cargo run --release -p aeolian_model --example bench_passes`
//! Prints particle-steps/s (advance), cell-updates/s (collapse, entrain, deposit).

use aeolian_model::passes::{self, Counters};
use aeolian_model::*;
use std::time::Instant;

fn main() {
    let scene = Scene::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/scenes/demo1_ripples.ron"))).unwrap();
    let bed = scene.build_bed(std::path::Path::new(".")).unwrap();
    let mut sim = CpuSimulation::new(&scene.params(), bed).unwrap();
    sim.run_steps(1500); // spin up to a steady airborne population
    let k = *sim.kernel();
    let airborne = sim.counters.airborne();
    println!("state: {} airborne grains in a pool of {}, {} cells, {} threads", airborne, k.capacity, k.cell_count, rayon::current_num_threads());

    // Single-thread flight kernel.
    let (mut p, mut v) = ([0.0f32, 0.0, 0.01], [2.0f32, 0.0, 0.5]);
    let n = 5_000_000;
    let t = Instant::now();
    for _ in 0..n {
        (p, v) = kernel::flight_step(&k, p, v, &kernel::WindEnv::bare(&k, 0.0), k.dt);
        if p[2] < 0.0 {
            p[2] = 0.01;
            v = [2.0, 0.0, 0.5];
        }
    }
    let s = t.elapsed().as_secs_f64();
    println!("flight_step (1 thread):   {:7.1} M steps/s  ({p:?})", n as f64 / s / 1e6);

    let reps = 200;
    let mut parts = sim.particles.clone();
    let t = Instant::now();
    let mut c = Counters::default();
    for i in 0..reps {
        let mut q = parts.clone();
        let r = passes::advance(&k, sim.step + i, &sim.bed, None, &mut q);
        c.particle_steps += r.counters.particle_steps;
        if i == reps - 1 {
            parts = q;
        }
    }
    let s = t.elapsed().as_secs_f64();
    println!("advance (all threads):    {:7.1} M particle-steps/s ({} per step; includes a pool copy)", c.particle_steps as f64 / s / 1e6, c.particle_steps / reps as u64);

    let t = Instant::now();
    let mut bed = sim.bed.clone();
    let mut pool = sim.particles.clone();
    let mut pending = vec![0u32; k.cell_count as usize];
    for i in 0..reps {
        passes::entrain(&k, sim.step + i, &mut bed, &mut pool, &mut pending, None, &mut c);
    }
    let s = t.elapsed().as_secs_f64();
    println!("entrain:                  {:7.1} µs per step ({:.0} M cells/s)", s / reps as f64 * 1e6, k.cell_count as f64 * reps as f64 / s / 1e6);


    let mut delta = Vec::new();
    let t = Instant::now();
    for _ in 0..reps {
        passes::collapse(&k, &mut bed, None, &mut delta);
    }
    let s = t.elapsed().as_secs_f64();
    println!("collapse:                 {:7.1} M cell-updates/s", k.cell_count as f64 * reps as f64 / s / 1e6);
}
