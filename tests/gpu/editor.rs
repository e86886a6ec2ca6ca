//! The editor's core on the GPU: placement on the displaced surface, save/load, undo of plant
//! edits (wind field bit for bit) and the sand balance of sculpt strokes.

use aeolian_model::sculpt::{apply_sculpt, merge_deltas, Brush, BrushMode};
use aeolian_model::*;
use bevy::prelude::*;
use bevy_aeolian::editor::{self, Edit, EditorFiles, PlantPreset};
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::{Plant, SandClock, SandField, SandStatus, SandVegetation};
use bevy_aeolian::render::{SandRenderSettings, SandSurface};

fn editor_app() -> App {
    let mut app = headless::build_app(&HeadlessOptions { substeps_per_frame: 20, log: false, render: true, editor: true }).unwrap_or_else(|e| panic!("{e}"));
    app.insert_resource(SandRenderSettings { particles: false, ..Default::default() });
    app
}

fn start(app: &mut App, p: SandParams, bed: SandBed) {
    let status = headless::start(app, SandField { params: p, initial_bed: bed });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
}

/// A still 64 × 64 field of 1 cm cells, 4 mm of sand with a 5 cm bump over cells
/// 20..30 × 28..36 (its top at (0.25, 0.054, 0.32) m).
fn bump_field() -> (SandParams, SandBed) {
    let (w, h, cell) = (64u32, 64u32, 0.01f64);
    let p = SandParams { width: w, height: h, cell_size_m: cell, friction_velocity_m_s: 0.0, max_particles: 16, ..Default::default() };
    let q = p.advanced.sand_quantum_m;
    let mut bed = SandBed::uniform(w, h, (0.004 / q) as i32);
    for j in 28..36 {
        for i in 20..30 {
            bed.sand_q[(j * w + i) as usize] += (0.05 / q) as i32;
        }
    }
    (p, bed)
}

/// A camera, a known 5 cm bump: the cursor over the bump's top maps, through the editor's
/// placement path (cursor → ray → displaced surface → plant), to a plant standing on the top,
/// not on the flat mesh below.
pub fn placement_lands_on_the_displaced_bump() {
    let (p, bed) = bump_field();
    let mut app = editor_app();
    start(&mut app, p, bed);
    let target = headless::image_target(&mut app, UVec2::new(320, 240));
    let cam = app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), Transform::from_xyz(0.05, 0.45, 0.75).looking_at(Vec3::new(0.25, 0.0, 0.32), Vec3::Y))).id();
    for _ in 0..3 {
        headless::frame(&mut app);
    }
    let top = Vec3::new(0.25, 0.054, 0.32);
    let (camera, gt) = {
        let e = app.world().entity(cam);
        (e.get::<Camera>().unwrap().clone(), *e.get::<GlobalTransform>().unwrap())
    };
    let cursor = camera.world_to_viewport(&gt, top).expect("bump in view");
    let ray = camera.viewport_to_world(&gt, cursor).unwrap();
    let hit = editor::pick_surface(headless::field_component::<SandSurface>(&app).expect("a sand field"), 1.0, ray).expect("ray hits the field");
    let preset = PlantPreset::palette()[0].clone();
    let id = editor::place_plant(app.world_mut(), &preset, hit.x, hit.z).unwrap();
    headless::frame(&mut app);
    let e = editor::find_plant(app.world_mut(), id).unwrap();
    let at = app.world().get::<Transform>(e).unwrap().translation;
    let flat_t = -ray.origin.y / ray.direction.y;
    let flat = ray.origin + ray.direction.as_vec3() * flat_t;
    println!("    cursor ({:.1}, {:.1}) px → plant at ({:.4}, {:.4}, {:.4}) m; bump top ({:.3}, {:.3}, {:.3}); flat mesh would give ({:.3}, 0, {:.3})", cursor.x, cursor.y, at.x, at.y, at.z, top.x, top.y, top.z, flat.x, flat.z);
    assert!((at - top).length() < 0.002, "plant {at} not on the bump top {top}");
    assert!((flat - top).xz().length() > 0.03, "test does not separate the displaced surface from the flat mesh");
    let spec = app.world().get::<Plant>(e).unwrap().spec(at);
    let veg = headless::field_component::<SandVegetation>(&app).expect("a sand field");
    assert_eq!(veg.plants, vec![spec], "the placed plant is in the baked field");
}

fn breezy(w: u32, h: u32) -> (SandParams, SandBed) {
    let mut p = SandParams { width: w, height: h, cell_size_m: 0.01, friction_velocity_m_s: 0.4, max_particles: 16384, ..Default::default() };
    p.advanced.sand_quantum_m = 8e-6;
    let mut bed = SandBed::uniform(w, h, (0.02 / 8e-6) as i32);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        *s += (rng::hash4(3, i as u32, 0, 0) % 25) as i32;
    }
    (p, bed)
}

/// Save → load reproduces the scene exactly: parameters, plants and every cell of the bed.
pub fn save_load_round_trip_is_exact() {
    let (mut p, bed) = breezy(48, 40);
    // The tussock and the 0.6 m trunk make this 0.48 × 0.40 m periodic field a dense lattice
    // (λ = 0.27, capped at 0.1: the sand keeps R_t = 0.44 of u*), so the wind is raised for
    // u* R_t to stay above the threshold and the bed to change before the save.
    p.friction_velocity_m_s = 0.8;
    let mut app = editor_app();
    start(&mut app, p, bed);
    let palette = PlantPreset::palette();
    let a = editor::place_plant(app.world_mut(), &palette[0], 0.12, 0.2).unwrap();
    editor::place_plant(app.world_mut(), &palette[2], 0.3, 0.1).unwrap();
    let e = editor::find_plant(app.world_mut(), a).unwrap();
    let mut spec = editor::plant_spec(app.world(), e).unwrap();
    spec.porosity = 0.3;
    editor::edit(app.world_mut(), Edit::Set { id: a, spec }).unwrap();
    headless::run_steps(&mut app, 150, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let dir = std::env::temp_dir().join(format!("aeolian_save_{}", std::process::id()));
    let path = dir.join("scene.ron");
    editor::request_save(app.world_mut(), &path).unwrap();
    let ok = headless::frames_until(&mut app, 64, |a| a.world().resource::<EditorFiles>().last.is_some());
    assert!(ok, "save never finished");
    let msg = app.world_mut().resource_mut::<EditorFiles>().last.take().unwrap();
    println!("    {}", msg.as_ref().unwrap_or_else(|e| panic!("{e}")));
    let saved_bed = editor::current_bed(app.world()).unwrap();
    let saved_params = headless::field_component::<SandField>(&app).expect("a sand field").params.clone();
    let mut saved_plants: Vec<PlantSpec> = app.world_mut().query::<(&Plant, &Transform)>().iter(app.world()).map(|(p, t)| p.spec(t.translation)).collect();
    saved_plants.sort_by(|x, y| x.position_m.partial_cmp(&y.position_m).unwrap());
    assert!(saved_bed != headless::field_component::<SandField>(&app).expect("a sand field").initial_bed, "the bed should have changed before saving");

    let mut app2 = editor_app();
    editor::load_scene(app2.world_mut(), &path).unwrap();
    for _ in 0..3 {
        headless::frame(&mut app2);
    }
    assert!(matches!(*headless::field_component::<SandStatus>(&app2).expect("a sand field"), SandStatus::Running { .. }));
    let loaded_heights = headless::read_heights(&mut app2).unwrap();
    assert_eq!(loaded_heights, saved_bed.sand_q, "sand differs after load");
    assert_eq!(headless::field_component::<SandField>(&app2).expect("a sand field").initial_bed.bedrock_q, saved_bed.bedrock_q);
    assert_eq!(headless::field_component::<SandField>(&app2).expect("a sand field").params, saved_params, "parameters differ after load");
    let mut loaded_plants: Vec<PlantSpec> = app2.world_mut().query::<(&Plant, &Transform)>().iter(app2.world()).map(|(p, t)| p.spec(t.translation)).collect();
    loaded_plants.sort_by(|x, y| x.position_m.partial_cmp(&y.position_m).unwrap());
    assert_eq!(loaded_plants, saved_plants, "plants differ after load");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The main world's wind field (its worker-thread bake waited for).
fn wind_bits(app: &mut App) -> Vec<u32> {
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(app.world_mut());
    let veg = headless::field_component::<SandVegetation>(&app).expect("a sand field");
    veg.field.as_ref().map(|f| f.cells.iter().flat_map(|c| c.iter().map(|v| v.to_bits())).collect()).unwrap_or_default()
}

/// Editing a plant through the editor changes the wind field on the next frame; undo brings
/// back the previous one bit for bit; redo the edited one.
pub fn plant_edit_and_undo_restore_the_wind_field() {
    let (p, bed) = breezy(64, 48);
    let mut app = editor_app();
    start(&mut app, p, bed);
    let id = editor::place_plant(app.world_mut(), &PlantPreset::palette()[1], 0.2, 0.24).unwrap();
    headless::frame(&mut app);
    let before = wind_bits(&mut app);
    assert!(!before.is_empty(), "no wind field after placing a shrub");
    let e = editor::find_plant(app.world_mut(), id).unwrap();
    let mut spec = editor::plant_spec(app.world(), e).unwrap();
    spec.breadth_m *= 1.5;
    spec.position_m.0 += 0.05;
    editor::edit(app.world_mut(), Edit::Set { id, spec }).unwrap();
    headless::frame(&mut app);
    let edited = wind_bits(&mut app);
    let changed = before.iter().zip(&edited).filter(|(a, b)| a != b).count();
    assert!(changed > 0, "the edit did not change the wind field");
    assert!(editor::undo(app.world_mut()));
    headless::frame(&mut app);
    assert_eq!(wind_bits(&mut app), before, "undo did not restore the wind field bit for bit");
    assert!(editor::redo(app.world_mut()));
    headless::frame(&mut app);
    assert_eq!(wind_bits(&mut app), edited, "redo did not restore the edited wind field");
    // Delete and undo: the plant comes back, and with it the same field.
    editor::edit(app.world_mut(), Edit::Despawn { id }).unwrap();
    headless::frame(&mut app);
    assert!(wind_bits(&mut app).is_empty());
    assert!(editor::undo(app.world_mut()));
    headless::frame(&mut app);
    assert_eq!(wind_bits(&mut app), edited);
    println!("    {changed} wind values changed by the edit; undo/redo/delete restore them bit for bit");
}

/// Sculpt strokes: the GPU applies exactly what the CPU twin does on the same bed, the
/// counters report it, and bed + airborne = initial + added − removed.
pub fn sculpt_strokes_keep_the_sand_balance() {
    let (p, bed) = breezy(64, 48);
    let quantum = p.advanced.sand_quantum_m;
    let mut app = editor_app();
    start(&mut app, p.clone(), bed);
    headless::run_steps(&mut app, 100, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let now = headless::read_heights(&mut app).unwrap();
    let mut cpu = editor::current_bed(app.world()).unwrap();
    assert_eq!(cpu.sand_q, now);
    let strokes = [
        Brush { mode: BrushMode::Raise, center_m: (0.2, 0.2), radius_m: 0.06, amount_m: 0.003 },
        Brush { mode: BrushMode::Lower, center_m: (0.45, 0.3), radius_m: 0.05, amount_m: 1.0 },
        Brush { mode: BrushMode::Smooth, center_m: (0.3, 0.25), radius_m: 0.2, amount_m: 1.0 },
    ];
    let before = headless::stats(&app);
    let mut requested = Vec::new();
    let mut all = Vec::new();
    for b in &strokes {
        let d = aeolian_model::sculpt::brush_delta(&cpu, p.cell_size_m, quantum, b);
        requested.push(editor::sculpt(app.world_mut(), b).unwrap());
        all.extend(d);
    }
    let expect = apply_sculpt(&mut cpu, &merge_deltas(&all));
    headless::frame(&mut app);
    let gpu = headless::read_heights(&mut app).unwrap();
    let st = headless::stats(&app);
    assert_eq!(gpu, cpu.sand_q, "GPU sculpt differs from the CPU twin");
    assert_eq!(st.stats.sculpt_added - before.stats.sculpt_added, expect.added);
    assert_eq!(st.stats.sculpt_removed - before.stats.sculpt_removed, expect.removed);
    assert!(expect.added > 0 && expect.removed > 0);
    assert!((expect.removed as i64) < -requested[1], "the lower stroke should hit the bedrock and take less than asked");
    let total = |a: &App, sand: &[i32]| sand.iter().map(|&v| v as i64).sum::<i64>() + headless::stats(a).stats.counters.airborne() as i64;
    assert_eq!(total(&app, &gpu), st.expected_sand() as i64, "bed + airborne ≠ initial + added − removed");
    // Keep simulating: the balance still holds.
    headless::run_steps(&mut app, 200, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let later = headless::read_heights(&mut app).unwrap();
    let st2 = headless::stats(&app);
    assert_eq!(total(&app, &later), st2.expected_sand() as i64);
    println!(
        "    requested {:+} / {:+} / {:+} quanta (raise / lower / smooth); applied +{} −{}; sand {} = initial {} + added − removed",
        requested[0], requested[1], requested[2], expect.added, expect.removed, st2.expected_sand(), st2.initial_sand
    );
}

/// A still field (u* = 0: nothing launches or lands) of `w × h` 1 cm cells whose collapse runs
/// every step, four iterations: what only an edit, a retune or a plant change can move.
fn still_collapsing(w: u32, h: u32) -> SandParams {
    let mut p = SandParams { width: w, height: h, cell_size_m: 0.01, friction_velocity_m_s: 0.0, max_particles: 16, ..Default::default() };
    p.advanced.collapse_interval_steps = 1;
    p.advanced.collapse_iterations = 4;
    p
}

/// A pile sculpted on a still field avalanches: with u* = 0 nothing launches or lands, so the
/// edit itself must open the collapse gate (until 2026-12-24 it did not, and a sculpted cliff
/// stood forever on a calm bed). The GPU bed equals the CPU twin's after as many collapse
/// iterations, the slope comes down to the angle of repose, and sand is exact.
pub fn sculpted_pile_avalanches_on_a_still_field() {
    let (w, h) = (48u32, 40u32);
    let p = still_collapsing(w, h);
    let q = p.advanced.sand_quantum_m;
    let mut app = editor_app();
    start(&mut app, p.clone(), SandBed::uniform(w, h, (0.004 / q) as i32));
    // The start's collapse finds the flat bed clean and shuts the gate.
    headless::run_steps(&mut app, 20, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let mut cpu = editor::current_bed(app.world()).unwrap();
    assert_eq!(cpu.sand_q, headless::read_heights(&mut app).unwrap());
    let st0 = headless::stats(&app);
    let brush = Brush { mode: BrushMode::Raise, center_m: (0.24, 0.2), radius_m: 0.05, amount_m: 0.05 };
    let d = aeolian_model::sculpt::brush_delta(&cpu, p.cell_size_m, q, &brush);
    let added = apply_sculpt(&mut cpu, &merge_deltas(&d)).added;
    editor::sculpt(app.world_mut(), &brush).unwrap();
    let steep = cpu.max_slope_deg(p.cell_size_m, q);
    assert!(added > 0 && steep > p.repose_angle_deg + 10.0, "the pile must be steeper than the repose angle: {steep:.1}°");
    headless::run_steps(&mut app, 200, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let gpu = headless::read_heights(&mut app).unwrap();
    let st = headless::stats(&app);
    let iters = st.stats.counters.collapse_iterations - st0.stats.counters.collapse_iterations;
    let moved = st.stats.counters.collapse_moved - st0.stats.counters.collapse_moved;
    assert!(moved > 0, "the sculpted pile did not avalanche ({iters} collapse iterations ran)");
    let k = st.setup.as_ref().expect("a running field").kernel;
    let mut delta = Vec::new();
    let cpu_moved: u64 = (0..iters).map(|_| aeolian_model::passes::collapse(&k, &mut cpu, None, &mut delta)).sum();
    assert_eq!((moved, &gpu), (cpu_moved, &cpu.sand_q), "GPU collapse after the sculpt differs from the CPU twin");
    let settled = cpu.max_slope_deg(p.cell_size_m, q);
    assert!(settled < p.repose_angle_deg + 1.0, "the pile stands at {settled:.1}° after {iters} iterations (repose {}°)", p.repose_angle_deg);
    assert_eq!(gpu.iter().map(|&v| v as u64).sum::<u64>() + st.stats.counters.airborne(), st.expected_sand(), "sand not exact");
    // A lower repose angle set live on the still, settled bed: the retune opens the gate too.
    let mut gentler = p.clone();
    gentler.repose_angle_deg = 25.0;
    editor::tune(app.world_mut(), gentler.clone()).unwrap();
    headless::run_steps(&mut app, 400, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let st2 = headless::stats(&app);
    assert!(st2.stats.counters.collapse_moved > st.stats.counters.collapse_moved, "a lower repose angle moved no sand on the still field");
    let relaxed = SandBed { sand_q: headless::read_heights(&mut app).unwrap(), ..SandBed::uniform(w, h, 0) }.max_slope_deg(p.cell_size_m, q);
    assert!(relaxed < gentler.repose_angle_deg + 1.0, "after the retune the pile stands at {relaxed:.1}°");
    println!("    sculpted pile {steep:.1}° → {settled:.1}° in {iters} collapse iterations ({moved} quanta moved), as the CPU twin; repose 25° set live → {relaxed:.1}°");
}

/// A trunk holds the sand of its cells (no avalanche into or out of a trunk); moved away on a
/// still field, it frees them and they avalanche: the plant edit opens the collapse gate, as
/// the CPU twin's `set_plants` marks its bed dirty (until 2026-12-24 the GPU's did not).
pub fn a_moved_trunk_frees_its_sand_on_a_still_field() {
    let (w, h) = (48u32, 40u32);
    let p = still_collapsing(w, h);
    let q = p.advanced.sand_quantum_m;
    // A 5 cm block of 10 × 10 cells around (0.2, 0.2) m, the trunk (6 cm across) in its middle.
    let mut bed = SandBed::uniform(w, h, (0.004 / q) as i32);
    for j in 15..25 {
        for i in 15..25 {
            bed.sand_q[(j * w + i) as usize] += (0.05 / q) as i32;
        }
    }
    let mut app = editor_app();
    start(&mut app, p.clone(), bed);
    let trunk = PlantPreset::palette().into_iter().find(|x| x.kind == PlantKind::Trunk).expect("a trunk preset");
    let id = editor::place_plant(app.world_mut(), &trunk, 0.2, 0.2).unwrap();
    // The block around the trunk slumps; the trunk's own cells keep their 5 cm.
    headless::run_steps(&mut app, 400, |_| {}).unwrap();
    let moved_held = headless::stats(&app).stats.counters.collapse_moved;
    headless::run_steps(&mut app, 40, |_| {}).unwrap();
    let st0 = headless::stats(&app);
    assert!(moved_held > 0, "the block around the trunk did not slump");
    assert_eq!(st0.stats.counters.collapse_moved, moved_held, "the bed around the trunk is not settled yet");
    let e = editor::find_plant(app.world_mut(), id).unwrap();
    let mut spec = editor::plant_spec(app.world(), e).unwrap();
    spec.position_m.0 += 0.15;
    editor::edit(app.world_mut(), Edit::Set { id, spec }).unwrap();
    headless::run_steps(&mut app, 200, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let st = headless::stats(&app);
    let freed = st.stats.counters.collapse_moved - st0.stats.counters.collapse_moved;
    assert!(freed > 0, "the sand the trunk held did not avalanche once it moved away");
    let gpu = headless::read_heights(&mut app).unwrap();
    let bed_now = SandBed { sand_q: gpu.clone(), ..SandBed::uniform(w, h, 0) };
    let slope = bed_now.max_slope_deg(p.cell_size_m, q);
    assert!(slope < p.repose_angle_deg + 1.0, "the freed column stands at {slope:.1}° (repose {}°)", p.repose_angle_deg);
    assert_eq!(gpu.iter().map(|&v| v as u64).sum::<u64>() + st.stats.counters.airborne(), st.expected_sand(), "sand not exact");
    println!("    {moved_held} quanta slumped around the trunk, {freed} more once it moved away; steepest slope now {slope:.1}°");
}

/// Live settings: lowering u* to zero stops aerodynamic entrainment at once while the bed and
/// the grains in the air stay (sand conserved); a buffer-sizing change is refused, naming
/// the field; retune messages sent in one frame apply in order.
pub fn live_retune_keeps_the_field() {
    use bevy_aeolian::plugin::SandRetune;
    let (p, bed) = breezy(48, 40);
    let mut app = editor_app();
    start(&mut app, p.clone(), bed.clone());
    headless::run_steps(&mut app, 100, |_| {}).unwrap();
    let aero = |a: &App| {
        let c = headless::stats(a).stats.counters;
        c.launches - c.ejections
    };
    assert!(aero(&app) > 0);
    let mut calm = p.clone();
    calm.friction_velocity_m_s = 0.0;
    editor::tune(app.world_mut(), calm.clone()).unwrap();
    headless::frame(&mut app);
    assert_eq!(headless::field_component::<SandRetune>(&app).expect("a sand field").result, Some(Ok(())));
    assert_eq!(headless::field_component::<SandField>(&app).expect("a sand field").params, calm);
    headless::run_steps(&mut app, 5, |_| {}).unwrap();
    let a0 = aero(&app);
    headless::run_steps(&mut app, 200, |_| {}).unwrap();
    assert_eq!(aero(&app), a0, "aerodynamic launches went on after u* = 0");
    // Still air: the grains that were flying come down (the saltation passes keep running
    // while any are in flight).
    let airborne_calm = headless::stats(&app).stats.counters.airborne();
    assert_eq!(airborne_calm, 0, "grains stayed in the air after u* = 0");
    // Nor are their last impacts' ejecta left waiting: the passes run until they launch.
    assert_eq!(headless::stats(&app).stats.counters.ejecta_pending(), 0, "the calm field went idle with ejecta still asked for");
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let sand = headless::read_heights(&mut app).unwrap();
    let st = headless::stats(&app);
    assert_eq!(sand.iter().map(|&v| v as u64).sum::<u64>() + st.stats.counters.airborne(), bed.total_sand(), "retune lost sand");
    let mut bigger = calm.clone();
    bigger.max_particles *= 2;
    editor::tune(app.world_mut(), bigger).unwrap();
    headless::frame(&mut app);
    match headless::field_component::<SandRetune>(&app).expect("a sand field").result.clone() {
        Some(Err(e)) => assert_eq!(e.field, "max_particles"),
        other => panic!("a particle-budget change must be refused live, got {other:?}"),
    }
    // The wind back, as messages: two in one frame apply in order, the last stands;
    // transport resumes on the same bed, sand still exact.
    let mut gusty = p.clone();
    gusty.friction_velocity_m_s = 0.9;
    app.world_mut().write_message(bevy_aeolian::edits::SandRetuneRequest { field: None, params: gusty });
    app.world_mut().write_message(bevy_aeolian::edits::SandRetuneRequest { field: None, params: p.clone() });
    headless::frame(&mut app);
    assert_eq!(headless::field_component::<SandRetune>(&app).expect("a sand field").result, Some(Ok(())));
    assert_eq!(headless::field_component::<SandField>(&app).expect("a sand field").params, p, "the last retune message stands");
    headless::run_steps(&mut app, 100, |_| {}).unwrap();
    let resumed = headless::stats(&app).stats.counters;
    assert!(aero(&app) > a0 && resumed.deposits > st.stats.counters.deposits, "transport did not resume");
    app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
    let sand = headless::read_heights(&mut app).unwrap();
    let st = headless::stats(&app);
    assert_eq!(sand.iter().map(|&v| v as u64).sum::<u64>() + st.stats.counters.airborne(), bed.total_sand(), "retune back lost sand");
    println!("    {a0} aerodynamic launches before u* → 0, none after, all grains landed; transport resumed; budget change refused");
}

/// The editor on a moved, rotated and scaled field: a world ray picks the displaced bump
/// in field coordinates (`pick_field`), the plant placed there is a child of the field and
/// stands on the bump in the world; the scatter brush (seeded Poisson-disk) places its
/// plants as children too, no two stems closer than their breadth and none on the first
/// plant, each undoable.
pub fn scatter_and_pick_on_a_moved_field() {
    let (p, bed) = bump_field();
    let mut app = editor_app();
    let at = Transform::from_xyz(4.0, 1.0, -2.0).with_rotation(Quat::from_rotation_y(0.6)).with_scale(Vec3::splat(1.5));
    let field = SandField { params: p, initial_bed: bed };
    let frame = bevy_aeolian::plugin::FieldFrame::new(&field, &at.into());
    let e = headless::spawn_field(&mut app, field, at);
    for _ in 0..4 {
        headless::frame(&mut app);
    }
    let top = frame.to_world(Vec3::new(0.25, 0.054, 0.32));
    let ray = Ray3d::new(top + Vec3::new(0.3, 1.0, 0.2), Dir3::new(-Vec3::new(0.3, 1.0, 0.2)).unwrap());
    let hit = editor::pick_field(app.world(), ray).expect("the ray meets the field");
    assert!((frame.to_world(hit) - top).length() < 0.003, "picked {} (world {}) vs the bump top {top}", hit, frame.to_world(hit));
    let preset = PlantPreset { breadth_m: 0.03, height_m: 0.03, ..PlantPreset::palette()[0].clone() };
    let first = editor::place_plant(app.world_mut(), &preset, hit.x, hit.z).unwrap();
    headless::frame(&mut app);
    let pe = editor::find_plant(app.world_mut(), first).unwrap();
    assert_eq!(app.world().get::<ChildOf>(pe).map(|c| c.parent()), Some(e), "an editor plant is a child of its field");
    let world_base = app.world().get::<GlobalTransform>(pe).unwrap().translation();
    assert!((world_base.xz() - top.xz()).length() < 0.003, "plant at {world_base}, bump top {top}");
    let placed = editor::scatter_plants(app.world_mut(), &preset, 0.3, 0.3, 0.25, 150.0, 5).unwrap();
    headless::frame(&mut app);
    let specs: Vec<PlantSpec> = editor::field_plants(app.world_mut(), e).into_iter().map(|(_, s)| s).collect();
    println!("    scattered {placed} plants ({} asked), {} on the field", (150.0f32 * std::f32::consts::PI * 0.25 * 0.25).round(), specs.len());
    assert!(placed >= 25 && specs.len() == placed + 1, "{placed} placed");
    for (i, a) in specs.iter().enumerate() {
        for b in &specs[..i] {
            let d = ((a.position_m.0 - b.position_m.0).powi(2) + (a.position_m.1 - b.position_m.1).powi(2)).sqrt();
            assert!(d >= 0.5 * (a.breadth_m + b.breadth_m) - 1e-6, "stems overlap: {a:?} {b:?}");
        }
    }
    assert!(editor::undo(app.world_mut()));
    assert_eq!(editor::field_plants(app.world_mut(), e).len(), placed);
}

/// Bevy scenes: plants with their style saved as a `DynamicWorld` (Bevy 0.19's DynamicScene)
/// to RON text and written into a fresh app re-bake an identical wind field; the settings
/// and status types are registered for reflection.
pub fn plants_round_trip_through_a_dynamic_world() {
    use bevy::ecs::entity::EntityHashMap;
    use bevy::ecs::reflect::AppTypeRegistry;
    use bevy::world_serialization::serde::WorldDeserializer;
    use bevy::world_serialization::DynamicWorldBuilder;
    use bevy_aeolian::render::PlantStyle;
    use serde::de::DeserializeSeed;
    let p = SandParams { width: 64, height: 32, cell_size_m: 0.02, friction_velocity_m_s: 0.3, max_particles: 1024, ..Default::default() };
    let bed = SandBed::uniform(64, 32, 5000);
    let plants = [
        (PlantSpec { kind: PlantKind::Porous, position_m: (0.3, 0.3), height_m: 0.1, breadth_m: 0.12, porosity: 0.4, drag_coefficient: None }, Some(PlantStyle::GrassTussock)),
        (PlantSpec { kind: PlantKind::Trunk, position_m: (0.8, 0.35), height_m: 0.4, breadth_m: 0.05, porosity: 0.0, drag_coefficient: Some(1.1) }, Some(PlantStyle::Cactus)),
        (PlantSpec { kind: PlantKind::Porous, position_m: (1.1, 0.2), height_m: 0.2, breadth_m: 0.2, porosity: 0.6, drag_coefficient: None }, None),
    ];
    let mut a = editor_app();
    let fa = headless::spawn_field(&mut a, SandField { params: p.clone(), initial_bed: bed.clone() }, Transform::from_xyz(2.0, 0.0, 1.0));
    for (spec, style) in &plants {
        let mut e = a.world_mut().spawn((Plant::from_spec(spec), ChildOf(fa)));
        if let Some(s) = style {
            e.insert(*s);
        }
    }
    for _ in 0..3 {
        headless::frame(&mut a);
    }
    let registry = a.world().resource::<AppTypeRegistry>().clone();
    {
        let r = registry.read();
        for name in ["SandRenderSettings", "SandClock", "SandStatus", "Plant", "PlantStyle", "PlantKind", "Transform", "ChildOf"] {
            assert!(r.iter().any(|t| t.type_info().type_path_table().short_path() == name), "{name} is not registered");
        }
    }
    // Only the plants, with the components a plant is made of (its visual child stays out).
    let es: Vec<Entity> = a.world_mut().query_filtered::<Entity, With<Plant>>().iter(a.world()).collect();
    let text = {
        let r = registry.read();
        let world = DynamicWorldBuilder::from_world(a.world(), &r)
            .deny_all_resources()
            .allow_component::<Plant>()
            .allow_component::<Transform>()
            .allow_component::<ChildOf>()
            .allow_component::<PlantStyle>()
            .extract_entities(es.into_iter())
            .build();
        world.serialize(&r).expect("RON")
    };
    println!("    {} bytes of RON, e.g. {}", text.len(), text.lines().find(|l| l.contains("Plant\"")).unwrap_or("").trim());
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(a.world_mut());
    let veg_a = headless::field_component::<SandVegetation>(&a).unwrap().field.clone().expect("a bake");

    let mut b = editor_app();
    let fb = headless::spawn_field(&mut b, SandField { params: p, initial_bed: bed }, Transform::from_xyz(2.0, 0.0, 1.0));
    let rb = b.world().resource::<AppTypeRegistry>().clone();
    let loaded = {
        let r = rb.read();
        let mut server = b.world().resource::<bevy::prelude::AssetServer>().clone();
        WorldDeserializer { type_registry: &r, load_from_path: &mut server }.deserialize(&mut ron::Deserializer::from_str(&text).unwrap()).expect("the RON loads")
    };
    // The plants' parent in the saved world is field A: it maps to field B.
    let mut map = EntityHashMap::default();
    map.insert(fa, fb);
    loaded.write_to_world(b.world_mut(), &mut map).expect("written into the world");
    for _ in 0..3 {
        headless::frame(&mut b);
    }
    bevy_aeolian::cpu_wind_bake::finish_cpu_bakes(b.world_mut());
    let veg_b = headless::field_component::<SandVegetation>(&b).unwrap().field.clone().expect("a bake");
    let (pa, pb) = (headless::field_component::<SandVegetation>(&a).unwrap().plants.clone(), headless::field_component::<SandVegetation>(&b).unwrap().plants.clone());
    assert_eq!(pa, pb, "the round-tripped plants differ:\n{text}");
    assert!(*veg_a == *veg_b, "the round-tripped plants bake a different wind field");
    let styles: Vec<PlantStyle> = b.world_mut().query::<&PlantStyle>().iter(b.world()).copied().collect();
    assert_eq!(styles.len(), 2);
    assert!(styles.contains(&PlantStyle::Cactus) && styles.contains(&PlantStyle::GrassTussock));
}

/// A retune that regroups entrainment while grains fly (4 096 groups → 700): the ejecta
/// that impacts asked for under the old grouping still launch or are dropped — entrain's
/// per-group masks of pending cells strand none. With the wind off afterwards, every grain
/// lands, and ejecta asked for = launched + dropped, exactly.
pub fn regrouping_entrainment_strands_no_ejecta() {
    let (w, h) = (64u32, 64u32);
    let mut p = SandParams { width: w, height: h, cell_size_m: 0.01, friction_velocity_m_s: 0.5, max_particles: 16384, ..Default::default() };
    p.advanced.sand_quantum_m = 8e-6;
    let bed = SandBed::uniform(w, h, (0.02 / 8e-6) as i32);
    let mut app = editor_app();
    start(&mut app, p.clone(), bed.clone());
    headless::run_steps(&mut app, 300, |_| {}).unwrap();
    let before = headless::stats(&app).stats.counters;
    assert!(before.airborne() > 100 && before.ejecta_requested > 1000, "too little splashing to test: {} in flight, {} ejecta", before.airborne(), before.ejecta_requested);
    let mut calm = p.clone();
    calm.friction_velocity_m_s = 0.0;
    calm.advanced.entrain_groups = 700;
    app.world_mut().write_message(bevy_aeolian::edits::SandRetuneRequest { field: None, params: calm });
    headless::frame(&mut app);
    // Still air: run until the last grain is down (a few seconds of rebounds at most).
    for _ in 0..20 {
        headless::run_steps(&mut app, 200, |_| {}).unwrap();
        if headless::stats(&app).stats.counters.airborne() == 0 {
            break;
        }
    }
    let c = headless::stats(&app).stats.counters;
    println!("    {} ejecta asked for, {} launched, {} dropped; {} in flight at the retune, {} after", c.ejecta_requested, c.ejections, c.ejecta_dropped, before.airborne(), c.airborne());
    assert_eq!(c.airborne(), 0, "grains stayed in the air after u* = 0");
    assert!(c.ejecta_requested > before.ejecta_requested, "no ejecta asked for after the retune");
    assert_eq!(c.ejecta_requested, c.ejections + c.ejecta_dropped, "ejecta asked for but never launched or dropped");
}
