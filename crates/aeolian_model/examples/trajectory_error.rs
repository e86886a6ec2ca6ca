//! Hop-length error of each integrator against an RK4 dt = 1e-5 s reference (REFERENCE item 3
//! setup: start at z = d, v0 at 40°, until back at z = d), across dt.
//! `cargo run --release -p aeolian_model --example trajectory_error`

use aeolian_model::kernel::{self, KernelParams};
use aeolian_model::{Integrator, SandParams};

fn hop(k: &KernelParams, d: f32, v0: f32, dt: f32) -> f32 {
    let a = 40f32.to_radians();
    let (mut p, mut v) = ([0.0f32, 0.0, d], [v0 * a.cos(), 0.0, v0 * a.sin()]);
    for _ in 0..10_000_000 {
        let (p1, v1) = kernel::flight_step(k, &k.wind_ratio, p, v, &kernel::WindEnv::bare(k, 0.0), dt);
        if !(p1[2] > d) && v1[2] < 0.0 {
            let f = (p[2] - d) / (p[2] - p1[2]);
            return p[0] + f * (p1[0] - p[0]);
        }
        if !p1[0].is_finite() {
            return f32::NAN;
        }
        (p, v) = (p1, v1);
    }
    f32::NAN
}

fn main() {
    let d = 0.15e-3;
    println!("| integrator | dt (ms) | hop error, u* 0.3 v0 1 | u* 0.4 v0 0.5 | u* 0.4 v0 2 |");
    println!("|---|---|---|---|---|");
    let cases = [(0.3, 1.0f32), (0.4, 0.5), (0.4, 2.0)];
    let make = |u: f64, integ| {
        let mut p = SandParams { grain_diameter_m: d, friction_velocity_m_s: u, ..Default::default() };
        p.advanced.integrator = integ;
        KernelParams::new(&p, 0.0)
    };
    let refs: Vec<f32> = cases.iter().map(|&(u, v0)| hop(&make(u, Integrator::Rk4), d as f32, v0, 1e-5)).collect();
    for integ in [Integrator::ExplicitEuler, Integrator::Exponential, Integrator::Rk4] {
        for dt_ms in [0.5f32, 1.0, 2.0, 4.0, 6.0, 8.0] {
            let errs: Vec<String> = cases
                .iter()
                .zip(&refs)
                .map(|(&(u, v0), r)| format!("{:+.2} %", (hop(&make(u, integ), d as f32, v0, dt_ms * 1e-3) / r - 1.0) * 100.0))
                .collect();
            println!("| {integ:?} | {dt_ms} | {} |", errs.join(" | "));
        }
    }
}
