//! How much a scene's plants attenuate transport, against what Raupach's drag partition
//! predicts for their frontal-area index (issue 13 item 2): runs the scene on the CPU with
//! its plants and again without them (same seed and bed), and compares the mean sand flux and
//! the airborne grain-steps over the last third of the run; a third run, bare sand at the
//! share of the wind's stress the partition leaves the sand (u* × R_t), is the prediction in
//! the model's own flux law. A fourth line, with no run, takes the law's flux cell by cell
//! under the baked wind (partition and wakes together). The partition's lines use the
//! field's λ; the bake's cover is a biweight window's of 10 mean plant heights, which on a
//! periodic field sums the plants' images and comes to about the field's λ, and on an open
//! field counts none beyond the edges (the trunk scene: a far weaker cover than printed).
//! `cargo run --release -p aeolian_model --example cover_attenuation -- assets/scenes/demo4_vegetation_cover.ron [seconds, default 150; 0: the predictions only]`

use aeolian_model::*;
use std::path::Path;

/// What a run did over the last third of its time.
struct Window {
    /// Mean flux, kg m⁻¹ s⁻¹.
    flux: f64,
    /// Airborne grain-steps.
    grain_steps: u64,
    /// Flights that ended in a canopy (trapped) and on the bed (impacts).
    traps: u64,
    impacts: u64,
    /// Launches refused because the grain pool was full: a run with many measures the pool,
    /// not the wind.
    refused: u64,
}

fn run(scene: &Scene, dir: &Path, with_plants: bool, u_star_scale: f64, seconds: f64) -> Result<Window, String> {
    let bed0 = scene.build_bed(dir).map_err(|e| e.to_string())?;
    let mut p = scene.params();
    p.friction_velocity_m_s *= u_star_scale;
    let mut sim = CpuSimulation::new(&p, bed0.clone()).map_err(|e| e.to_string())?;
    if with_plants {
        sim.set_plants(&scene.plants).map_err(|e| e.to_string())?;
    }
    let steps = (seconds / scene.dt_s).round() as u32;
    let spin_up = steps * 2 / 3;
    sim.run_steps(spin_up);
    let c0 = sim.counters;
    sim.run_steps(steps - spin_up);
    let c1 = sim.counters;
    // Open edges: what came in and went out is accounted too.
    if sim.total_sand() as i64 != bed0.total_sand() as i64 + sim.net_inflow() {
        return Err("sand not conserved".into());
    }
    let window_s = (steps - spin_up) as f64 * scene.dt_s;
    let flux = scene::mean_flux(&p, c1.flux_pos_um - c0.flux_pos_um, c1.flux_neg_um - c0.flux_neg_um, window_s);
    Ok(Window { flux, grain_steps: c1.particle_steps - c0.particle_steps, traps: c1.plant_traps - c0.plant_traps, impacts: c1.impacts - c0.impacts, refused: c1.throttled - c0.throttled })
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let path = Path::new(args.get(1).map(String::as_str).unwrap_or("assets/scenes/demo4_vegetation_cover.ron"));
    let seconds: f64 = args.get(2).map_or(Ok(150.0), |s| s.parse().map_err(|e| format!("{e}")))?;
    let scene = Scene::load(path).map_err(|e| e.to_string())?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let p = scene.params();
    let area = p.width as f64 * p.height as f64 * p.cell_size_m * p.cell_size_m;
    let live: Vec<&PlantSpec> = scene.plants.iter().filter(|s| !s.is_inert()).collect();
    // The frontal-area index as the partition counts it (each plant's b h × C_d / C_d(β = 0),
    // `PlantSpec::partition_area_m2`), and the plain Σ b h / A beside it.
    let lambda = live.iter().map(|s| s.partition_area_m2()).sum::<f64>() / area;
    let lambda_frontal = live.iter().map(|s| s.breadth_m * s.height_m).sum::<f64>() / area;
    let (u, ut, law) = (p.friction_velocity_m_s, p.threshold(), p.advanced.flux_law);
    // The part of λ the bake counts as a cover (none for isolated plants, all above 2 λ_min).
    let weight = vegetation::cover_weight(lambda);
    let r = 1.0 / vegetation::cover_wind_factor(lambda);
    // The flux law at the share of the stress the cover leaves the sand (u* R_t: the onset is
    // R93's raised threshold u*t / R_t) over the law at u*.
    let q = |us: f64| physics::saturated_flux(law, us, ut, p.grain_diameter_m, &p.advanced.materials);
    let predicted = if u / r > ut && q(u) > 0.0 { q(u / r) / q(u) } else { 0.0 };
    println!(
        "{}: {} plants, λ = Σ b h (C_d / C_d(0)) / A = {lambda:.4} (Σ b h / A = {lambda_frontal:.4}), cover weight {weight:.3}; Raupach's partition leaves the sand R_t² = {:.3} of the stress (u* {u} → {:.3} m/s; the threshold × {r:.3}, {ut:.3} → {:.3} m/s): predicted flux ratio {predicted:.3} ({law:?} law)",
        scene.name,
        live.len(),
        1.0 / (r * r),
        u / r,
        ut * r
    );
    // The partition and the wakes together, cell by cell, with no run: the law's saturated
    // flux under each cell's baked wind over the law at u* (trunk cells carry no bed). It
    // leaves out what a run adds: sand the canopies trap and the flux's lag behind the wind
    // over a saturation length, which smooths the wakes' dips.
    if let Some(field) = vegetation::bake(&p, &scene.plants) {
        let sand: Vec<usize> = (0..field.cells.len()).filter(|&i| !field.is_trunk(i)).collect();
        let sum: f64 = sand.iter().map(|&i| q(u * field.cells[i][0] as f64)).sum();
        let n = sand.len();
        let mean_factor = field.cells.iter().map(|c| c[0] as f64).sum::<f64>() / field.cells.len() as f64;
        let local = if q(u) > 0.0 && n > 0 { sum / n as f64 / q(u) } else { 0.0 };
        println!(
            "the baked wind (partition and wakes): mean factor {mean_factor:.3}; the law's flux cell by cell under it over the law at u*: {local:.3} ({:.3} of the partition's {predicted:.3}; where the bake's cover is the field's λ, the wakes' share)",
            if predicted > 0.0 { local / predicted } else { 0.0 }
        );
    }
    if seconds <= 0.0 {
        return Ok(()); // the predictions only
    }
    let t = std::time::Instant::now();
    let plants = run(&scene, dir, true, 1.0, seconds)?;
    let bare = run(&scene, dir, false, 1.0, seconds)?;
    let share = run(&scene, dir, false, 1.0 / r, seconds)?;
    let ratio = |a: f64, b: f64| if b > 0.0 { format!("{:.3}", a / b) } else { "– (no transport without plants)".into() };
    println!(
        "measured over the last third of {seconds} s ({:.0} s wall; sand conserved): flux {:.3e} with plants, {:.3e} kg/m/s bare, ratio {}; airborne grain-steps {} / {}, ratio {}; flights ended in a canopy {} against {} on the bed ({:.4} of all); launches refused by the full pool {} / {}",
        t.elapsed().as_secs_f64(),
        plants.flux,
        bare.flux,
        ratio(plants.flux, bare.flux),
        plants.grain_steps,
        bare.grain_steps,
        ratio(plants.grain_steps as f64, bare.grain_steps as f64),
        plants.traps,
        plants.impacts,
        plants.traps as f64 / (plants.traps + plants.impacts).max(1) as f64,
        plants.refused,
        bare.refused
    );
    println!(
        "bare sand at u* × R_t = {:.3} m/s (the partition's prediction in the model's own flux law): flux {:.3e} kg/m/s, ratio to bare {}; airborne grain-steps {}, ratio {}",
        u / r,
        share.flux,
        ratio(share.flux, bare.flux),
        share.grain_steps,
        ratio(share.grain_steps as f64, bare.grain_steps as f64)
    );
    Ok(())
}
