//! Flux saturation length (REFERENCE item 11; Andreotti, Claudin & Pouliquen 2010). For each
//! u*, on a long narrow field in the default mode (literature splash, tiled wind feedback),
//! CPU backend:
//! 1. periodic: the saturated flux q_sat (no edge);
//! 2. open, no inflow: the fetch — where q(x) first reaches 50 % and 90 % of q_sat;
//! 3. open, inflow ½ q_sat: the relaxation q(x) = q_sat − (q_sat − q0) e^{−x/L} fitted to the
//!    time-averaged profile — L is the saturation length of the continuum models.
//!
//! With `--step-from U0`, REFERENCE item 11's step in u*: each field at u* is fed the
//! saturated flux of u* = U0 (from a periodic run at U0; the grains enter as every inflow
//! does) and the same relaxation is fitted — a saturated flux meeting a stronger wind at the
//! edge; the no-inflow run is skipped. With U0 = u* the field is fed its own saturated flux:
//! the flux should then stay at q_sat from the edge, and the bed show no imprint of where the
//! incoming grains land (the edge's bed change is printed in 4 cm bands).
//!
//! With `--kinematics`, only the periodic run, and the saltation layer it carries instead
//! (REFERENCE item 3: over an erodible bed the grains' hop height and speed hardly change
//! with u* — Creyssels et al. 2009, Ho et al. 2011, Martin & Kok 2017, Pähtz et al. 2021):
//! the grains in flight sampled every few steps — their mean height above the bed, the height
//! below which half the flux flies, the mean downwind speed of all of them and of those above
//! 1 cm (the saltating ones), the flux and the bed's fluid shear.
//!
//! `cargo run --release -p aeolian_model --example saturation_length -- [--u 0.35,0.4,0.5]
//!   [--d 0.0002] [--length 4] [--width 0.16] [--spinup 8] [--seconds 20] [--seed 1]
//!   [--tile 0.25] [--csv FILE] [--kinematics] [--step-from U0]`

use aeolian_model::analysis::flux_profile::{fetch_to, fit_relaxation, FluxProfile};
use aeolian_model::passes::{self, AIRBORNE};
use aeolian_model::*;
use std::fmt::Write as _;
use std::time::Instant;

struct Run {
    profile: Vec<(f64, f64)>,
    bed_shear: f32,
    /// The bed's change over the run (spin-up included) by column, mean over the width, mm.
    bed_change_mm: Vec<f64>,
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
    let (w, h) = (p.width as usize, p.height as usize);
    let bed_change_mm = (0..w)
        .map(|x| (0..h).map(|y| (sim.bed.sand_q[y * w + x] - bed.sand_q[y * w + x]) as f64).sum::<f64>() / h as f64 * p.advanced.sand_quantum_m * 1e3)
        .collect();
    Run { profile: prof.flux(p.quantum_mass_kg()), bed_shear: sim.feedback.bed_shear_velocity_m_s, bed_change_mm }
}

/// The bed's change from the upwind edge to 1.2 m, in 4 cm bands (mm), and the deepest band
/// there: the imprint of how the incoming grains land.
fn edge_bed(r: &Run, dx: f64) -> String {
    let band = (0.04 / dx).round().max(1.0) as usize;
    let bands: Vec<f64> = r.bed_change_mm.chunks(band).take((1.2 / (band as f64 * dx)) as usize).map(|c| c.iter().sum::<f64>() / c.len() as f64).collect();
    let (i, lo) = bands.iter().enumerate().fold((0, f64::MAX), |a, (i, &v)| if v < a.1 { (i, v) } else { a });
    let rest: Vec<f64> = r.bed_change_mm.iter().skip((2.0 / dx) as usize).copied().collect();
    let far = rest.iter().sum::<f64>() / rest.len().max(1) as f64;
    format!(
        "deepest {lo:+.3} mm at {:.2}–{:.2} m (beyond 2 m: {far:+.3} mm); by 4 cm: {}",
        i as f64 * band as f64 * dx,
        (i + 1) as f64 * band as f64 * dx,
        bands.iter().map(|v| format!("{v:+.2}")).collect::<Vec<_>>().join(" ")
    )
}

/// The mean flux over a run's profile (a periodic run's: its saturated flux), kg/m/s.
fn mean_flux(r: &Run) -> f64 {
    r.profile.iter().map(|v| v.1).sum::<f64>() / r.profile.len() as f64
}

/// A run's profile every 40 cm, "x:q" pairs.
fn every_40_cm(r: &Run) -> String {
    r.profile.iter().step_by(4).map(|(x, v)| format!("{x:.2}:{v:.4}")).collect::<Vec<_>>().join(" ")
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
    let strip = |u: f64| {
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
        p
    };
    if args.iter().any(|a| a == "--kinematics") {
        println!("| u* (m/s) | grains in flight | mean height (mm) | flux half-height (mm) | mean v_x, all (m/s) | mean v_x above 1 cm (m/s) | share above 1 cm | q (kg/m/s) | bed u* (m/s) | wall (s) |");
        println!("|---|---|---|---|---|---|---|---|---|---|");
        for &u in &winds {
            kinematics(&strip(u), spinup, seconds);
        }
        return;
    }
    if let Some(u0) = args.iter().position(|a| a == "--step-from").map(|_| num("--step-from", "0")) {
        let t0 = Instant::now();
        let q0_sat = mean_flux(&run(&strip(u0), spinup, seconds));
        println!("a step in u* at the upwind edge: the saturated flux of u* = {u0} m/s ({q0_sat:.4} kg/m/s, periodic, {:.0} s) flows into fields at u*:", t0.elapsed().as_secs_f64());
        println!("| u* (m/s) | q_sat periodic (kg/m/s) | inflow / q_sat | L (m) | q_sat, q0 of the fit (kg/m/s) | fit rms / q_sat | wall (s) |");
        println!("|---|---|---|---|---|---|---|");
        for &u in &winds {
            let t0 = Instant::now();
            let mut p = strip(u);
            let q_sat = mean_flux(&run(&p, spinup, seconds));
            p.advanced.edges = Edges::Open;
            p.advanced.inflow_flux_kg_m_s = q0_sat;
            let fed = run(&p, spinup, seconds);
            let fit = fit_relaxation(&fed.profile);
            println!("| {u} | {q_sat:.4} | {:.2} | {:.2} | {:.4}, {:.4} | {:.3} | {:.0} |", q0_sat / q_sat, fit.length_m, fit.q_sat, fit.q0, fit.rms, t0.elapsed().as_secs_f64());
            eprintln!("  u* {u}, q_sat({u0}) in, q every 40 cm: {}", every_40_cm(&fed));
            eprintln!("  u* {u}, q_sat({u0}) in, q every 10 cm to 1.2 m: {}", fed.profile.iter().take(12).map(|(_, v)| format!("{v:.4}")).collect::<Vec<_>>().join(" "));
            eprintln!("  u* {u}, q_sat({u0}) in, bed change: {}", edge_bed(&fed, dx));
        }
        return;
    }
    let mut csv = String::from("u_star_m_s,case,x_m,q_kg_m_s\n");
    println!("| u* (m/s) | q_sat periodic (kg/m/s) | fetch to 50 % / 90 %, no inflow (m) | L from ½ q_sat inflow (m) | q_sat, q0 of the fit (kg/m/s) | fit rms / q_sat | wall (s) |");
    println!("|---|---|---|---|---|---|---|");
    for &u in &winds {
        let t0 = Instant::now();
        let mut p = strip(u);
        let periodic = run(&p, spinup, seconds);
        let q_sat = mean_flux(&periodic);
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
        eprintln!("  u* {u}: bed shear periodic {:.3}, open {:.3}, fed {:.3} m/s", periodic.bed_shear, bare.bed_shear, fed.bed_shear);
        eprintln!("  no inflow, q every 40 cm: {}", every_40_cm(&bare));
        eprintln!("  ½ q_sat in, q every 40 cm: {}", every_40_cm(&fed));
        eprintln!("  ½ q_sat in, bed change: {}", edge_bed(&fed, dx));
    }
    let out = get("--csv", "");
    if !out.is_empty() {
        std::fs::write(&out, csv).expect("write csv");
        eprintln!("wrote {out}");
    }
}

/// The periodic run's saltation layer (`--kinematics`): one table row.
fn kinematics(p: &SandParams, spinup: f64, seconds: f64) {
    let t0 = Instant::now();
    let (u, length, width) = (p.friction_velocity_m_s, p.width as f64 * p.cell_size_m, p.height as f64 * p.cell_size_m);
    let bed = SandBed::uniform(p.width, p.height, 20_000);
    let mut sim = CpuSimulation::new(p, bed.clone()).expect("valid scene");
    sim.run_steps((spinup / p.dt_s).round() as u32);
    let k = *sim.kernel();
    let (mut n, mut sum_z, mut sum_vx, mut n_hi, mut sum_vx_hi) = (0u64, 0.0f64, 0.0f64, 0u64, 0.0f64);
    // Flux (Σ v_x) by height above the bed, 1 mm bins to 0.5 m.
    let mut flux_by_z = vec![0.0f64; 500];
    let every = 5u32;
    let samples = ((seconds / p.dt_s) as u32 / every).max(1);
    let flux0 = sim.counters.flux_pos_um as f64 - sim.counters.flux_neg_um as f64;
    for _ in 0..samples {
        sim.run_steps(every);
        for g in sim.particles.iter().filter(|g| g.flags == AIRBORNE) {
            let z = (g.pos[2] - passes::surface_bilinear(&k, &sim.bed, g.pos[0], g.pos[1])).max(0.0) as f64;
            let vx = (g.vel[0] * k.wind_dir_x + g.vel[1] * k.wind_dir_y) as f64;
            n += 1;
            sum_z += z;
            sum_vx += vx;
            if z > 0.01 {
                n_hi += 1;
                sum_vx_hi += vx;
            }
            flux_by_z[((z * 1e3) as usize).min(499)] += vx;
        }
    }
    assert_eq!(sim.total_sand(), bed.total_sand(), "sand not conserved");
    let total: f64 = flux_by_z.iter().sum();
    let mut acc = 0.0;
    let half = flux_by_z.iter().position(|&f| {
        acc += f;
        acc >= 0.5 * total
    });
    // Flux: the counters' net downwind metres travelled (µm), over the sampled time and area.
    let t = samples as f64 * every as f64 * p.dt_s;
    let q = (sim.counters.flux_pos_um as f64 - sim.counters.flux_neg_um as f64 - flux0) * 1e-6 * p.quantum_mass_kg() / (t * length * width);
    let nf = n.max(1) as f64;
    println!(
        "| {u} | {:.0} | {:.1} | {} | {:.2} | {:.2} | {:.2} | {q:.4} | {:.3} | {:.0} |",
        nf / samples as f64,
        sum_z / nf * 1e3,
        half.map_or("–".into(), |h| format!("{:.1}", h as f64 + 0.5)),
        sum_vx / nf,
        sum_vx_hi / n_hi.max(1) as f64,
        n_hi as f64 / nf,
        sim.feedback.bed_shear_velocity_m_s,
        t0.elapsed().as_secs_f64()
    );
}
