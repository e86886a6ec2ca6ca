//! Flux saturation length (REFERENCE item 11; Andreotti, Claudin & Pouliquen 2010). For each
//! u*, on a long narrow field in the default mode (literature splash, tiled wind feedback),
//! CPU backend:
//! 1. periodic: the saturated flux q_sat (no edge);
//! 2. open, no inflow: the fetch — where q(x) first reaches 50 % and 90 % of q_sat;
//! 3. open, inflow ½ q_sat: the relaxation q(x) = q_sat − (q_sat − q0) e^{−x/L} fitted to the
//!    time-averaged profile — L is the saturation length of the continuum models.
//!
//! `cargo run --release -p aeolian_model --example saturation_length -- [--u 0.35,0.4,0.5]
//!   [--d 0.0002] [--length 4] [--width 0.16] [--spinup 8] [--seconds 20] [--seed 1]
//!   [--tile 0.25] [--csv FILE]`

use aeolian_model::analysis::flux_profile::{fetch_to, fit_relaxation, FluxProfile};
use aeolian_model::*;
use std::fmt::Write as _;
use std::time::Instant;

struct Run {
    profile: Vec<(f64, f64)>,
    bed_shear: f32,
}

fn run(p: &SandParams, spinup: f64, seconds: f64) -> Run {
    let bed = SandBed::uniform(p.width, p.height, 20_000);
    let mut sim = CpuSimulation::new(p, bed.clone()).expect("valid scene");
    sim.run_steps((spinup / p.dt_s).round() as u32);
    let mut prof = FluxProfile::new(sim.kernel(), 0.1);
    let every = 5u32;
    for _ in 0..((seconds / p.dt_s) as u32 / every) {
        sim.run_steps(every);
        prof.sample(&sim.particles);
    }
    assert_eq!(sim.total_sand() as i64, bed.total_sand() as i64 + sim.net_inflow(), "sand not accounted");
    Run { profile: prof.flux(p.quantum_mass_kg()), bed_shear: sim.feedback.bed_shear_velocity_m_s }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |name: &str, default: &str| -> String {
        args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
    };
    let num = |name: &str, default: &str| -> f64 { get(name, default).parse().unwrap_or_else(|_| panic!("{name}: not a number")) };
    let winds: Vec<f64> = get("--u", "0.35,0.4,0.5").split(',').map(|s| s.parse().expect("--u: numbers")).collect();
    let (d, length, width) = (num("--d", "0.0002"), num("--length", "4"), num("--width", "0.16"));
    let (spinup, seconds, seed, tile) = (num("--spinup", "8"), num("--seconds", "20"), num("--seed", "1") as u64, num("--tile", "0.25"));
    let dx = 0.01;
    let mut csv = String::from("u_star_m_s,case,x_m,q_kg_m_s\n");
    println!("| u* (m/s) | q_sat periodic (kg/m/s) | fetch to 50 % / 90 %, no inflow (m) | L from ½ q_sat inflow (m) | q_sat, q0 of the fit (kg/m/s) | fit rms / q_sat | wall (s) |");
    println!("|---|---|---|---|---|---|---|");
    for &u in &winds {
        let t0 = Instant::now();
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
        p.advanced.sand_quantum_m = 4e-6;
        p.advanced.feedback_tile_m = tile;
        let periodic = run(&p, spinup, seconds);
        let q_sat = periodic.profile.iter().map(|v| v.1).sum::<f64>() / periodic.profile.len() as f64;
        p.advanced.edges = Edges::Open;
        let bare = run(&p, spinup, seconds);
        p.advanced.inflow_flux_kg_m_s = 0.5 * q_sat;
        let fed = run(&p, spinup, seconds);
        let fit = fit_relaxation(&fed.profile);
        for (case, r) in [("periodic", &periodic), ("open", &bare), ("half_inflow", &fed)] {
            for (x, v) in &r.profile {
                let _ = writeln!(csv, "{u},{case},{x:.3},{v:.6e}");
            }
        }
        let f = |v: Option<f64>| v.map_or("> field".to_string(), |x| format!("{x:.2}"));
        println!("| {u} | {q_sat:.4} | {} / {} | {:.2} | {:.4}, {:.4} | {:.3} | {:.0} |",
            f(fetch_to(&bare.profile, q_sat, 0.5)), f(fetch_to(&bare.profile, q_sat, 0.9)), fit.length_m, fit.q_sat, fit.q0, fit.rms, t0.elapsed().as_secs_f64());
        let line = |r: &Run| r.profile.iter().step_by(4).map(|(x, v)| format!("{x:.2}:{v:.4}")).collect::<Vec<_>>().join(" ");
        eprintln!("  u* {u}: bed shear periodic {:.3}, open {:.3}, fed {:.3} m/s", periodic.bed_shear, bare.bed_shear, fed.bed_shear);
        eprintln!("  no inflow, q every 40 cm: {}", line(&bare));
        eprintln!("  ½ q_sat in, q every 40 cm: {}", line(&fed));
    }
    let out = get("--csv", "");
    if !out.is_empty() {
        std::fs::write(&out, csv).expect("write csv");
        eprintln!("wrote {out}");
    }
}
