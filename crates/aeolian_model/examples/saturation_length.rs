//! Flux saturation length (REFERENCE item 11, Andreotti, Claudin & Pouliquen 2010): zero flux
//! comes in at the upwind edge of an open field, the flux q(x) grows downwind, and
//! q_sat (1 − e^{−x/L}) is fitted to its time average. Default mode (literature splash, wind
//! feedback), CPU backend.
//!
//! `cargo run --release -p aeolian_model --example saturation_length -- [--u 0.35,0.4,0.5]
//!   [--d 0.0002] [--length 4] [--width 0.16] [--spinup 8] [--seconds 20] [--seed 1] [--csv FILE]`

use aeolian_model::analysis::flux_profile::{fit_saturation, FluxProfile};
use aeolian_model::*;
use std::fmt::Write as _;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |name: &str, default: &str| -> String {
        args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
    };
    let num = |name: &str, default: &str| -> f64 { get(name, default).parse().unwrap_or_else(|_| panic!("{name}: not a number")) };
    let winds: Vec<f64> = get("--u", "0.35,0.4,0.5").split(',').map(|s| s.parse().expect("--u: numbers")).collect();
    let (d, length, width) = (num("--d", "0.0002"), num("--length", "4"), num("--width", "0.16"));
    let (spinup, seconds, seed) = (num("--spinup", "8"), num("--seconds", "20"), num("--seed", "1") as u64);
    let dx = 0.01;
    let mut csv = String::from("u_star_m_s,x_m,q_kg_m_s\n");
    println!("| u* (m/s) | q_sat (kg/m/s) | L (m) | fit rms / q_sat | bed shear at the end (m/s) | outflow (grains) | wall (s) |");
    println!("|---|---|---|---|---|---|---|");
    for &u in &winds {
        let mut p = SandParams {
            width: (length / dx).round() as u32,
            height: (width / dx).round() as u32,
            cell_size_m: dx,
            grain_diameter_m: d,
            friction_velocity_m_s: u,
            dt_s: 0.004,
            max_particles: 1 << 19,
            seed,
            ..Default::default()
        };
        p.advanced.edges = Edges::Open;
        p.advanced.sand_quantum_m = 4e-6;
        let bed = SandBed::uniform(p.width, p.height, 20_000);
        let mut sim = CpuSimulation::new(&p, bed.clone()).expect("valid scene");
        let t0 = Instant::now();
        sim.run_steps((spinup / p.dt_s).round() as u32);
        let mut prof = FluxProfile::new(sim.kernel(), 0.1);
        let every = 5u32;
        for _ in 0..((seconds / p.dt_s) as u32 / every) {
            sim.run_steps(every);
            prof.sample(&sim.particles);
        }
        assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow(), "sand not accounted");
        let q = prof.flux(p.quantum_mass_kg());
        let (qs, l, rms) = fit_saturation(&q);
        for (x, v) in &q {
            let _ = writeln!(csv, "{u},{x:.3},{v:.6e}");
        }
        println!("| {u} | {qs:.4} | {l:.2} | {rms:.3} | {:.3} | {} | {:.0} |", sim.feedback.bed_shear_velocity_m_s, sim.counters.outflow, t0.elapsed().as_secs_f64());
        let line: Vec<String> = q.iter().step_by(4).map(|(x, v)| format!("{x:.2}:{:.4}", v)).collect();
        eprintln!("  q(x) every 40 cm: {}", line.join(" "));
    }
    let out = get("--csv", "");
    if !out.is_empty() {
        std::fs::write(&out, csv).expect("write csv");
        eprintln!("wrote {out}");
    }
}
