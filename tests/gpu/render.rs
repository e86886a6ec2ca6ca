//! Rendering on the GPU (lavapipe in CI): the terrain material displaces the grid by the
//! simulated heights, the lit terrain shows the relief, and streaks draw the airborne grains.

use aeolian_model::*;
use bevy::camera::{OrthographicProjection, Projection, ScalingMode};
use bevy::core_pipeline::tonemapping::{DebandDither, Tonemapping};
use bevy::prelude::*;
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::{SandClock, SandField, SandStatus};
use bevy_aeolian::render::look_stats::{look_stats, luminance, srgb_to_linear};
use bevy_aeolian::render::{self, SandOverlay, SandRenderSettings, SandTerrain};

fn render_app(substeps: u32) -> App {
    headless::build_app(&HeadlessOptions { substeps_per_frame: substeps, log: std::env::var_os("AEOLIAN_LOG").is_some(), render: true, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"))
}

/// With `AEOLIAN_TEST_IMAGES=DIR`, keeps a rendered image for a look.
fn keep(img: &Image, name: &str) {
    if let Some(dir) = std::env::var_os("AEOLIAN_TEST_IMAGES") {
        let path = std::path::Path::new(&dir).join(name);
        let _ = std::fs::create_dir_all(&dir);
        if let Ok(d) = img.clone().try_into_dynamic() {
            let _ = d.to_rgb8().save(&path);
        }
    }
}

fn wait_for_terrain(app: &mut App) {
    let ok = headless::frames_until(app, 20, |a| a.world().iter_entities().any(|e| e.contains::<SandTerrain>()));
    assert!(ok, "the render plugin spawned no terrain");
}

/// A camera looking straight down on a `side` × `side` m field from above its centre,
/// orthographic, without tone mapping or dithering (pixels read back as the shader wrote
/// them): looking down −y with screen-up = −z, so column → +x and row → +z (field y).
fn top_down(side: f32) -> impl Bundle {
    (
        Projection::Orthographic(OrthographicProjection { scaling_mode: ScalingMode::Fixed { width: side, height: side }, ..OrthographicProjection::default_3d() }),
        Tonemapping::None,
        DebandDither::Disabled,
        Transform::from_xyz(side / 2.0, 1.0, side / 2.0).looking_at(Vec3::new(side / 2.0, 0.0, side / 2.0), Vec3::NEG_Z),
    )
}

/// The clear colour of the look tests: blue, which no lit sand is.
const LOOK_CLEAR: Color = Color::srgb(0.1, 0.2, 0.9);

/// A still field of `w × h` cells of `cell` m (no wind) whose sand surface is `base_m` plus
/// `relief(i, j)` metres at cell (i, j), rounded to quanta.
fn still_field(w: u32, h: u32, cell: f64, base_m: f64, relief: impl Fn(u32, u32) -> f64) -> (SandParams, SandBed) {
    let p = SandParams { width: w, height: h, cell_size_m: cell, friction_velocity_m_s: 0.0, max_particles: 16, ..Default::default() };
    let q = p.advanced.sand_quantum_m;
    let mut bed = SandBed::uniform(w, h, (base_m / q) as i32);
    for j in 0..h {
        for i in 0..w {
            bed.sand_q[(j * w + i) as usize] += (relief(i, j) / q).round() as i32;
        }
    }
    (p, bed)
}

/// One frame of a still field (`p` with no wind) drawn with `look` (streaks off, no albedo
/// variation) under `sun`, by a camera with `camera` (its transform, and a projection etc.),
/// into an image of `size`.
fn still_frame(p: &SandParams, bed: &SandBed, look: SandRenderSettings, sun: (DirectionalLight, Transform), size: UVec2, camera: impl Bundle) -> Image {
    still_frame_edited(p, bed, look, sun, size, camera, &[])
}

/// [`still_frame`] with `edits` sent before the two steps of the frame.
fn still_frame_edited(p: &SandParams, bed: &SandBed, look: SandRenderSettings, sun: (DirectionalLight, Transform), size: UVec2, camera: impl Bundle, edits: &[bevy_aeolian::edits::SandEdit]) -> Image {
    still_frame_with_mesh(p, bed, look, sun, size, camera, edits).0
}

/// [`still_frame_edited`], with the terrain mesh the frame was drawn with (segments of its
/// finest part as over the whole field, quads).
fn still_frame_with_mesh(p: &SandParams, bed: &SandBed, mut look: SandRenderSettings, sun: (DirectionalLight, Transform), size: UVec2, camera: impl Bundle, edits: &[bevy_aeolian::edits::SandEdit]) -> (Image, UVec2, u32) {
    let mut app = render_app(1);
    look.particles = false;
    look.terrain_look.albedo_variation = 0.0;
    app.insert_resource(look);
    app.insert_resource(ClearColor(LOOK_CLEAR));
    let status = headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed.clone() });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    app.world_mut().spawn(sun);
    let target = headless::image_target(&mut app, size);
    app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), camera));
    for &e in edits {
        app.world_mut().write_message(e);
    }
    headless::run_steps(&mut app, 2, |_| {}).unwrap();
    let img = headless::capture(&mut app, &target).unwrap();
    let t = app.world_mut().query::<&SandTerrain>().iter(app.world()).next().expect("a terrain").clone();
    (img, t.segments, t.quads)
}

/// Issue 15 item 6: the material follows the simulation. A flat still field in which sand is
/// added in one disc and removed from another (0.3 mm at their centres) just before the
/// frame: seen from straight above under a high sun, the added disc — fresh deposit in the
/// render field's recent-change channel — reads lighter than the untouched bed by about the
/// look's `fresh_lightness` (8 %) and the stripped one darker, and with `fresh_lightness` 0
/// all three match within 1 % (so the difference is the material, not the shading).
pub fn fresh_deposits_read_lighter_than_eroding_sand() {
    use bevy_aeolian::edits::{SandEdit, SandEditKind};
    let (w, h, cell) = (64u32, 64u32, 0.01f64);
    let (p, bed) = still_field(w, h, cell, 0.005, |_, _| 0.0);
    let side = (w as f64 * cell) as f32;
    let px = 128u32;
    let (add, remove, plain) = (Vec2::new(0.16, 0.32), Vec2::new(0.48, 0.32), [Vec2::new(0.32, 0.06), Vec2::new(0.32, 0.58)]);
    let edits = [
        SandEdit { field: None, kind: SandEditKind::Add { center: Vec3::new(add.x, 0.0, add.y), radius_m: 0.12, depth_m: 0.0003 } },
        SandEdit { field: None, kind: SandEditKind::Remove { center: Vec3::new(remove.x, 0.0, remove.y), radius_m: 0.12, depth_m: 0.0003 } },
    ];
    let shot = |lightness: f32| -> Vec<f32> {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = 1;
        look.terrain_look.glint_strength = 0.0;
        look.terrain_look.fresh_lightness = lightness;
        look.shade_interval_frames = 1;
        let camera = top_down(side);
        let img = still_frame_edited(&p, &bed, look, render::sun(60.0, 30.0, 4_000.0), UVec2::splat(px), camera, &edits);
        if lightness > 0.0 {
            keep(&img, "fresh_deposits.png");
        }
        luminance(&img)
    };
    // Mean luminance of the pixels within 5 cm of `c` (field metres).
    let mean_near = |lum: &[f32], c: Vec2| -> f64 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for row in 0..px {
            for col in 0..px {
                let at = Vec2::new((col as f32 + 0.5) / px as f32 * side, (row as f32 + 0.5) / px as f32 * side);
                if at.distance(c) < 0.05 {
                    sum += lum[(row * px + col) as usize] as f64;
                    n += 1;
                }
            }
        }
        sum / n as f64
    };
    for lightness in [0.08f32, 0.0] {
        let lum = shot(lightness);
        let reference = 0.5 * (mean_near(&lum, plain[0]) + mean_near(&lum, plain[1]));
        let (fresh, eroded) = (mean_near(&lum, add) / reference, mean_near(&lum, remove) / reference);
        println!("    fresh_lightness {lightness}: added disc {fresh:.4}, stripped disc {eroded:.4} of the untouched bed ({reference:.3})");
        if lightness > 0.0 {
            assert!((1.05..1.12).contains(&fresh), "fresh deposit not lighter by ~8 %: {fresh}");
            assert!((0.88..0.95).contains(&eroded), "eroded sand not darker by ~8 %: {eroded}");
        } else {
            assert!((fresh - 1.0).abs() < 0.01 && (eroded - 1.0).abs() < 0.01, "without the material the discs differ: {fresh}, {eroded}");
        }
    }
}

/// A still field that has gone quiet (its idle steps no longer rewrite the render field,
/// `GpuSandEngine::idle_steps_quiet`) still shows what changes it: a steep disc of sand added
/// by an edit appears in the next frame, and as it slumps (the edit opened the collapse gate)
/// the drawn surface follows the bed read back, seen top-down through the world-height overlay.
pub fn a_quiet_field_draws_later_edits_and_their_avalanche() {
    use bevy_aeolian::edits::{SandEdit, SandEditKind};
    let (w, h, cell) = (64u32, 64u32, 0.01f64);
    let (p, bed) = still_field(w, h, cell, 0.005, |_, _| 0.0);
    let q = p.advanced.sand_quantum_m;
    let mut app = render_app(1);
    let range = Vec2::new(0.0, 0.05);
    app.insert_resource(SandRenderSettings { overlay: SandOverlay::DebugWorldHeight, overlay_range_m: Some(range), particles: false, ..Default::default() });
    let status = headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    let px = 64u32;
    let target = headless::image_target(&mut app, UVec2::splat(px));
    let side = (w as f64 * cell) as f32;
    app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), top_down(side)));
    // Past the quiet watch: the relaxation time of the change channel and then some.
    let quiet = (bevy_aeolian::gpu::QUIET_AFTER_TAUS * bevy_aeolian::gpu::FIELD_CHANGE_TAU_S / p.dt_s).ceil() as u64 + 500;
    app.world_mut().resource_mut::<SandClock>().substeps_per_frame = 250;
    headless::run_steps(&mut app, quiet, |_| {}).unwrap();
    app.world_mut().resource_mut::<SandClock>().substeps_per_frame = 1;
    // The drawn surface (one pixel a cell, world height from the overlay's grey) and the bed
    // read back, in metres.
    let drawn_and_bed = |app: &mut App| -> (Vec<f32>, Vec<f32>) {
        let img = headless::capture(app, &target).unwrap();
        let data = img.data.as_ref().unwrap();
        app.world_mut().resource_mut::<SandClock>().remaining_steps = Some(0);
        let sand = headless::read_heights(app).unwrap();
        let drawn = (0..px * px).map(|i| range.x + srgb_to_linear(data[(i * 4) as usize]) * (range.y - range.x)).collect();
        let bed = (0..px * px).map(|i| (sand[((i / px) * w + i % px) as usize] as f64 * q) as f32).collect();
        (drawn, bed)
    };
    let mean_diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f32>() / a.len() as f32;
    let top = |b: &[f32]| b.iter().cloned().fold(0.0f32, f32::max);
    let (flat_drawn, flat_bed) = drawn_and_bed(&mut app);
    app.world_mut().write_message(SandEdit { field: None, kind: SandEditKind::Add { center: Vec3::new(0.32, 0.0, 0.32), radius_m: 0.05, depth_m: 0.04 } });
    headless::run_steps(&mut app, 1, |_| {}).unwrap();
    let (added_drawn, added_bed) = drawn_and_bed(&mut app);
    headless::run_steps(&mut app, 300, |_| {}).unwrap();
    let (slumped_drawn, slumped_bed) = drawn_and_bed(&mut app);
    // The mesh draws the bed bilinearly between vertices, so a pixel can sit a little off its
    // cell's height: compare the peaks, which the edit raises and the avalanche lowers.
    let flat = mean_diff(&flat_drawn, &flat_bed);
    let (bed_raised, drawn_raised) = (top(&added_bed) - top(&flat_bed), top(&added_drawn) - top(&flat_drawn));
    let (bed_slump, drawn_slump) = (top(&added_bed) - top(&slumped_bed), top(&added_drawn) - top(&slumped_drawn));
    println!(
        "    quiet flat bed drawn within {:.3} mm; the edit raised the peak {:.1} mm (drawn {:.1} mm); the avalanche lowered it {:.1} mm (drawn {:.1} mm)",
        flat * 1e3, bed_raised * 1e3, drawn_raised * 1e3, bed_slump * 1e3, drawn_slump * 1e3
    );
    assert!(flat < 1e-4, "the quiet flat bed is drawn {:.3} mm off", flat * 1e3);
    assert!(bed_slump > 0.003, "the disc did not slump ({:.1} mm): the test does not see the collapse", bed_slump * 1e3);
    assert!(drawn_raised > 0.8 * bed_raised, "the edit on the quiet field is not drawn: peak raised {:.1} mm, drawn {:.1} mm", bed_raised * 1e3, drawn_raised * 1e3);
    assert!((drawn_slump - bed_slump).abs() < 0.3 * bed_slump, "the drawn peak did not follow the avalanche: bed −{:.1} mm, drawn −{:.1} mm", bed_slump * 1e3, drawn_slump * 1e3);
}

/// A known bump (a 12 × 8-cell block raised by 3 cm) seen from straight above through an
/// orthographic camera, with the debug overlay that writes world y as grey: pixels well
/// inside the block read the block's top, pixels well outside the plain bed, and the raised
/// area sits where the block is. This is the vertex shader's displacement, not the CPU's.
pub fn terrain_displacement_matches_heights() {
    let (w, h, cell) = (64u32, 64u32, 0.01f64);
    let mut p = SandParams { width: w, height: h, cell_size_m: cell, friction_velocity_m_s: 0.0, max_particles: 16, ..Default::default() };
    p.advanced.collapse_interval_steps = 1_000_000;
    let q = p.advanced.sand_quantum_m;
    let base_q = (0.005 / q).round() as i32;
    let bump_q = (0.03 / q).round() as i32;
    let mut bed = SandBed::uniform(w, h, base_q);
    let (bx0, bx1, bz0, bz1) = (24u32, 36u32, 16u32, 24u32);
    for j in bz0..bz1 {
        for i in bx0..bx1 {
            bed.sand_q[(j * w + i) as usize] += bump_q;
        }
    }
    let mut app = render_app(1);
    let range = Vec2::new(0.0, 0.05);
    app.insert_resource(SandRenderSettings { overlay: SandOverlay::DebugWorldHeight, overlay_range_m: Some(range), particles: false, ..Default::default() });
    let status = headless::start(&mut app, SandField { params: p, initial_bed: bed });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    let px = 128u32;
    let target = headless::image_target(&mut app, UVec2::splat(px));
    let side = (w as f64 * cell) as f32;
    app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), top_down(side)));
    let img = headless::capture(&mut app, &target).unwrap();
    keep(&img, "bump_debug_height.png");
    let data = img.data.as_ref().unwrap();
    let m_per_px = side / px as f32;
    let world_y = |col: u32, row: u32| {
        let g = srgb_to_linear(data[((row * px + col) * 4) as usize]);
        range.x + g * (range.y - range.x)
    };
    let (inside_top, outside) = (0.035f32, 0.005f32);
    let (mut worst_in, mut worst_out, mut n_in, mut n_out) = (0.0f32, 0.0f32, 0, 0);
    let (mut raised, mut cx, mut cz) = (0u32, 0.0f64, 0.0f64);
    let c = cell as f32;
    for row in 0..px {
        for col in 0..px {
            let (x, z) = ((col as f32 + 0.5) * m_per_px, (row as f32 + 0.5) * m_per_px);
            let y = world_y(col, row);
            // Distance outside the block (negative inside), in metres.
            let dx = (bx0 as f32 * c - x).max(x - bx1 as f32 * c);
            let dz = (bz0 as f32 * c - z).max(z - bz1 as f32 * c);
            let d = dx.max(dz);
            if d < -1.01 * c {
                worst_in = worst_in.max((y - inside_top).abs());
                n_in += 1;
            } else if d > 1.01 * c {
                worst_out = worst_out.max((y - outside).abs());
                n_out += 1;
            }
            if y > 0.5 * (inside_top + outside) {
                raised += 1;
                cx += x as f64;
                cz += z as f64;
            }
        }
    }
    let tol = 0.0008;
    println!("    {n_in} px inside: worst |y − 3.5 cm| = {:.2} mm; {n_out} px outside: worst |y − 0.5 cm| = {:.2} mm", worst_in * 1e3, worst_out * 1e3);
    assert!(n_in > 100 && n_out > 1000);
    assert!(worst_in < tol, "bump top drawn at the wrong height: off by {worst_in} m");
    assert!(worst_out < tol, "plain bed drawn at the wrong height: off by {worst_out} m");
    let (cx, cz) = (cx / raised as f64, cz / raised as f64);
    let (ex, ez) = ((bx0 + bx1) as f64 / 2.0 * cell, (bz0 + bz1) as f64 / 2.0 * cell);
    let area = raised as f64 * (m_per_px as f64).powi(2);
    let block = ((bx1 - bx0) * (bz1 - bz0)) as f64 * cell * cell;
    println!("    raised area centre ({:.4}, {:.4}) m vs block centre ({ex:.4}, {ez:.4}); area {:.5} vs {block:.5} m²", cx, cz, area);
    assert!((cx - ex).abs() < 0.5 * m_per_px as f64 && (cz - ez).abs() < 0.5 * m_per_px as f64, "bump drawn in the wrong place");
    assert!((area / block - 1.0).abs() < 0.1, "bump drawn with the wrong footprint");
}

/// Oblique view of a rippling bed under a low sun after some simulated seconds: the image
/// shows terrain (not the clear colour), the relief's shading — the rippled frame over the
/// flat bed's frame seen the same way, pixel by pixel, which divides out the view-dependent
/// back-scatter of Oren–Nayar sand that both share — varies by more than 5 % and by more than
/// the flat frame's own variation, and with particles on the frame differs from the same
/// frame with particles off.
pub fn lit_terrain_and_streaks_render() {
    let (w, h) = (96u32, 96u32);
    let mut p = SandParams { width: w, height: h, cell_size_m: 0.01, friction_velocity_m_s: 0.45, max_particles: 65536, ..Default::default() };
    p.advanced.sand_quantum_m = 8e-6;
    let q = p.advanced.sand_quantum_m;
    let depth_q = (0.02 / q) as i32;
    let mut rippled = SandBed::uniform(w, h, depth_q);
    // Seed relief: 2 mm transverse ripples of 8 cm plus noise (the simulation then moves it).
    for j in 0..h {
        for i in 0..w {
            let x = i as f64 * 0.01;
            let z = 0.002 * (x * std::f64::consts::TAU / 0.08).sin() + 0.0002 * (rng::hash4(5, i, j, 0) as f64 / u32::MAX as f64);
            rippled.sand_q[(j * w + i) as usize] += (z / q).round() as i32 + (0.002 / q) as i32;
        }
    }
    let flat = SandBed::uniform(w, h, depth_q + (0.002 / q) as i32);
    let clear = Color::srgb(0.1, 0.2, 0.9);
    // (particles on, particles off) after `steps` steps.
    let shots = |bed: SandBed, steps: u64| -> (Image, Image) {
        let mut app = render_app(20);
        let mut look = SandRenderSettings::default();
        look.terrain_look.albedo_variation = 0.0;
        // The relief's shading alone (glints sparkle on flat sand too, and the haze of this
        // strong wind veils the relief: their own tests).
        look.terrain_look.glint_strength = 0.0;
        look.terrain_look.haze_strength = 0.0;
        app.insert_resource(look);
        app.insert_resource(ClearColor(clear));
        let status = headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed });
        assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
        wait_for_terrain(&mut app);
        app.world_mut().spawn(render::sun(15.0, 0.0, 12_000.0));
        let target = headless::image_target(&mut app, UVec2::new(160, 120));
        app.world_mut().spawn((
            Camera3d::default(),
            headless::image_render_target(&target),
            Transform::from_xyz(0.48, 0.35, 1.25).looking_at(Vec3::new(0.48, 0.0, 0.45), Vec3::Y),
        ));
        headless::run_steps(&mut app, steps, |_| {}).unwrap();
        let with = headless::capture(&mut app, &target).unwrap();
        app.world_mut().resource_mut::<SandRenderSettings>().particles = false;
        let without = headless::capture(&mut app, &target).unwrap();
        (with, without)
    };
    let (with, without) = shots(rippled, 400);
    let (flat_img, _) = shots(flat, 0);
    keep(&with, "ripples_streaks_on.png");
    keep(&without, "ripples_streaks_off.png");
    keep(&flat_img, "flat.png");
    let c = clear.to_srgba();
    let clear_px = [(c.red * 255.0).round() as i32, (c.green * 255.0).round() as i32, (c.blue * 255.0).round() as i32];
    let px = |img: &Image| -> Vec<[i32; 3]> { img.data.as_ref().unwrap().chunks_exact(4).map(|p| [p[0] as i32, p[1] as i32, p[2] as i32]).collect() };
    let (a, b) = (px(&with), px(&without));
    let is_clear = |p: &[i32; 3]| (0..3).all(|k| (p[k] - clear_px[k]).abs() <= 2);
    let terrain_frac = b.iter().filter(|p| !is_clear(p)).count() as f64 / b.len() as f64;
    // Shading over the terrain pixels of the particle-free frames, as relative std dev.
    let rel_std = |img: &Image| {
        let lum = luminance(img);
        let vals: Vec<f64> = px(img).iter().zip(&lum).filter(|(p, _)| !is_clear(p)).map(|(_, &l)| l as f64).collect();
        let mean = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
        let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len().max(1) as f64;
        var.sqrt() / mean.max(1e-9)
    };
    let (s_ripple, s_flat) = (rel_std(&without), rel_std(&flat_img));
    // The relief's own shading: rippled over flat, per pixel where both show terrain.
    let (lr, lf, pf) = (luminance(&without), luminance(&flat_img), px(&flat_img));
    let ratio: Vec<f64> = (0..b.len()).filter(|&i| !is_clear(&b[i]) && !is_clear(&pf[i])).map(|i| lr[i] as f64 / (lf[i] as f64).max(1e-6)).collect();
    let rmean = ratio.iter().sum::<f64>() / ratio.len().max(1) as f64;
    let s_relief = (ratio.iter().map(|v| (v - rmean).powi(2)).sum::<f64>() / ratio.len().max(1) as f64).sqrt() / rmean.max(1e-9);
    let changed = a.iter().zip(&b).filter(|(x, y)| (0..3).any(|k| (x[k] - y[k]).abs() > 6)).count();
    println!("    terrain covers {:.0} % of the image; shading rel. std {:.3} (rippled) vs {:.3} (flat), rippled/flat {s_relief:.3}; {changed} px differ with streaks", terrain_frac * 100.0, s_ripple, s_flat);
    assert!(terrain_frac > 0.5, "terrain not visible: {:.1} % non-clear pixels", terrain_frac * 100.0);
    assert!(s_relief > 0.05 && s_relief > s_flat, "shading does not follow the relief: rippled/flat varies {s_relief:.3} (flat alone {s_flat:.3})");
    assert!(changed > 30, "streaks change only {changed} pixels");
}

/// Issue 15 items 1 and 3 from rendered pixels: a rippled bed with cell-scale pits (2 mm
/// ripples of 8 cm and ±0.6 mm of per-cell noise, like Demo 1's bed) under a 12° sun, drawn
/// with the look before issue 15 (geometry 3×, the scene's flat ambient, Lambert) and with
/// the present defaults (true-height geometry with 3× normals, the clear sky from the sun
/// with the bounce from the sand, Oren–Nayar), both on the fast path lavapipe uses. The
/// shadowed sand is no longer one near-black value: p2/median rises ≥ 2.5× from < 0.2 to
/// 0.2–0.7 (the relief still reads), shadows are bluer than sunlit sand, and the dark blobs
/// (< ¼ of the median) drop ≥ 5×.
pub fn sky_light_and_shading_relief() {
    let (p, bed) = still_field(128, 128, 0.005, 0.02, |i, j| {
        let noise = rng::unit_open0(rng::hash4(9, i, j, 0)) as f64 - 0.5;
        0.001 * (i as f64 * 0.005 * std::f64::consts::TAU / 0.08).sin() + 0.0012 * noise
    });
    let c = LOOK_CLEAR.to_srgba();
    let clear_px = [(c.red * 255.0).round() as u8, (c.green * 255.0).round() as u8, (c.blue * 255.0).round() as u8];
    let shot = |old: bool| -> Image {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = 1;
        // Diffuse light only: white glints would count as sunlit sand (their own test).
        look.terrain_look.glint_strength = 0.0;
        if old {
            look.vertical_scale = 3.0;
            look.sky_from_sun = false;
            look.terrain_look.diffuse_roughness = 0.0;
            look.terrain_look.normal_prefilter = 0;
        } else {
            look.terrain_look.normal_scale = 3.0;
        }
        still_frame(&p, &bed, look, render::sun(12.0, 0.0, 15_000.0), UVec2::new(240, 160), Transform::from_xyz(0.32, 0.25, 0.95).looking_at(Vec3::new(0.32, 0.0, 0.3), Vec3::Y))
    };
    let (before, after) = (shot(true), shot(false));
    keep(&before, "look_before.png");
    keep(&after, "look_after.png");
    let (b, a) = (look_stats(&before, clear_px).expect("sand in view"), look_stats(&after, clear_px).expect("sand in view"));
    for (name, s) in [("before", &b), ("after", &a)] {
        println!(
            "    {name}: p2/median {:.3}, blue/red shadow {:.3} vs sun {:.3}, {} shadow colours, {} dark blobs",
            s.p2_over_median, s.blue_red_shadow, s.blue_red_sun, s.shadow_colours, s.dark_blobs
        );
    }
    assert!(b.p2_over_median < 0.2, "the old look should have near-black pits: p2/median {:.3}", b.p2_over_median);
    // The clear sky at 12° gives 42 % of the horizontal light (ASHRAE tau model), so a facet
    // in full self-shadow keeps ~0.4 of flat sunlit sand; the relief must still read.
    assert!(a.p2_over_median >= 0.2 && a.p2_over_median >= 2.5 * b.p2_over_median && a.p2_over_median <= 0.7, "sky light: p2/median {:.3} → {:.3}, want ≥ 0.2, ≥ 2.5× and ≤ 0.7", b.p2_over_median, a.p2_over_median);
    assert!(a.blue_red_shadow > a.blue_red_sun * 1.05, "shadows not bluer than sun: {:.3} vs {:.3}", a.blue_red_shadow, a.blue_red_sun);
    assert!(a.shadow_colours >= 8 && a.shadow_colours > 2 * b.shadow_colours, "shadow pixels nearly one value: {} colours (before {})", a.shadow_colours, b.shadow_colours);
    assert!(a.dark_blobs * 5 <= b.dark_blobs, "dark blobs {} → {}: not ≥ 5× fewer", b.dark_blobs, a.dark_blobs);
}

/// Issue 15 item 7: streaks no thinner than a pixel, fading instead, so the light they add
/// does not depend on the resolution. The same paused flight (grains over a flat bed, u* =
/// 0.45 m/s) seen by one camera at 320 × 180 and at 640 × 360: the streaks' added linear
/// luminance per image pixel (frame with streaks minus frame without) agrees within ±20 %
/// (coverage sampling keeps that on average even for sub-pixel streaks), and under a
/// half-pixel camera shift less than 0.4 of the streak light moves (sub-pixel streaks: 0.45,
/// since which of them cover a row of pixel centres flips).
pub fn streak_light_is_resolution_independent() {
    let (w, h) = (96u32, 96u32);
    let mut p = SandParams { width: w, height: h, cell_size_m: 0.01, friction_velocity_m_s: 0.45, max_particles: 65536, ..Default::default() };
    p.advanced.sand_quantum_m = 8e-6;
    let bed = SandBed::uniform(w, h, (0.02 / p.advanced.sand_quantum_m) as i32);
    let mut app = render_app(20);
    let mut look = SandRenderSettings::default();
    look.terrain_look.albedo_variation = 0.0;
    look.terrain_look.fast_lighting = 1;
    // Streaks 1.5 mm wide: under a pixel at both sizes (~4 and ~2 mm here), so both are
    // widened and faded, yet bright enough to measure above the 8-bit frame's rounding (the
    // default, a 0.15 mm grain's width, adds ~1 level a streak: rounding, not light).
    look.particle_look.width_m = 0.0015;
    app.insert_resource(look);
    app.insert_resource(ClearColor(LOOK_CLEAR));
    let status = headless::start(&mut app, SandField { params: p, initial_bed: bed });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    app.world_mut().spawn(render::sun(15.0, 0.0, 12_000.0));
    let sizes = [UVec2::new(320, 180), UVec2::new(640, 360)];
    let targets: Vec<Handle<Image>> = sizes.iter().map(|&s| headless::image_target(&mut app, s)).collect();
    for t in &targets {
        app.world_mut().spawn((Camera3d::default(), headless::image_render_target(t), Transform::from_xyz(0.48, 0.35, 1.25).looking_at(Vec3::new(0.48, 0.0, 0.45), Vec3::Y)));
    }
    headless::run_steps(&mut app, 300, |_| {}).unwrap();
    app.world_mut().resource_mut::<bevy_aeolian::clock::SandClock>().paused = true;
    let (mut added, mut streak_light) = (Vec::new(), Vec::new());
    for (i, t) in targets.iter().enumerate() {
        app.world_mut().resource_mut::<SandRenderSettings>().particles = true;
        let with = headless::capture(&mut app, t).unwrap();
        app.world_mut().resource_mut::<SandRenderSettings>().particles = false;
        let without = headless::capture(&mut app, t).unwrap();
        keep(&with, &format!("streaks_{}.png", sizes[i].x));
        let (a, b) = (luminance(&with), luminance(&without));
        added.push(a.iter().zip(&b).map(|(x, y)| (x - y) as f64).sum::<f64>() / a.len() as f64);
        streak_light.push(a.iter().zip(&b).map(|(x, y)| (x - y) as f64).collect::<Vec<f64>>());
    }
    // Under a half-pixel camera shift a streak narrower than a pixel either covers a row of
    // pixel centres or none, so which streaks show flips; drawn a pixel wide (faded), each
    // stays. Changed streak light per pixel between the two poses, over the streak light.
    let cam = app.world_mut().query_filtered::<Entity, With<Camera3d>>().iter(app.world()).next().unwrap();
    let pixel_m = 2.0 * 0.35f32.hypot(0.8) * (std::f32::consts::FRAC_PI_4 / 2.0).tan() / sizes[0].y as f32;
    app.world_mut().get_mut::<Transform>(cam).unwrap().translation.y += 0.5 * pixel_m;
    app.world_mut().resource_mut::<SandRenderSettings>().particles = true;
    let with = headless::capture(&mut app, &targets[0]).unwrap();
    app.world_mut().resource_mut::<SandRenderSettings>().particles = false;
    let without = headless::capture(&mut app, &targets[0]).unwrap();
    let shifted: Vec<f64> = luminance(&with).iter().zip(&luminance(&without)).map(|(x, y)| (x - y) as f64).collect();
    let flicker = shifted.iter().zip(&streak_light[0]).map(|(x, y)| (x - y).abs()).sum::<f64>() / streak_light[0].iter().sum::<f64>().max(1e-9);
    let airborne = headless::stats(&app).stats.counters.airborne();
    println!("    {airborne} grains in flight; streak light per pixel {:.5} at 320 × 180, {:.5} at 640 × 360 (ratio {:.3}); changed by a half-pixel camera shift: {flicker:.3} of it", added[0], added[1], added[1] / added[0]);
    assert!(airborne > 1000, "too few grains in flight: {airborne}");
    assert!(added[0] > 1e-4, "streaks add no light: {:.6}", added[0]);
    let r = added[1] / added[0];
    assert!((0.8..=1.25).contains(&r), "streak light changes with the resolution: ratio {r:.3}");
    // Drawn sub-pixel as they are, the same streaks change by 0.45 of their light here.
    assert!(flicker < 0.4, "streaks flicker under a half-pixel shift: {flicker:.3} of their light changes");
}

/// Issue 15 item 2: self-shadow from the compute pass. Mounds and a ridge on a flat bed,
/// seen from straight above under a 20° sun from −x on the fast path (no shadow map): the
/// pixels darker than 0.5 × the median are the cells `render::shade::shade_cells` (the CPU
/// twin) puts in shadow — > 80 % of each set lies in the other. The fast and PBR
/// (shadow-mapped) pictures of the same view agree within 0.05 in mean linear luminance.
pub fn self_shadow_matches_the_cpu_horizon() {
    use bevy_aeolian::render::shade::{shade_cells, ShadeUniform};
    let (w, h, cell) = (64u32, 64u32, 0.01f64);
    let (p, bed) = still_field(w, h, cell, 0.005, |i, j| {
        let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
        let mound = |cx: f64, cy: f64, r: f64, a: f64| a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (r * r)).exp();
        let ridge = if (40.0..44.0).contains(&x) && (8.0..30.0).contains(&y) { 0.02 } else { 0.0 };
        // Mounds steeper than the sun on their lee (max slope 0.86 a / r: 34°, 31°, 30°).
        mound(16.0, 20.0, 5.0, 0.04) + mound(30.0, 46.0, 7.0, 0.05) + mound(50.0, 52.0, 3.0, 0.02) + ridge
    });
    let q = p.advanced.sand_quantum_m;
    let surface: Vec<f32> = bed.bedrock_q.iter().zip(&bed.sand_q).map(|(&r, &s)| ((r + s) as f64 * q) as f32).collect();
    let (elevation, towards) = (20f32.to_radians(), Vec3::new(-1.0, 0.0, 0.0));
    let cpu = shade_cells(&surface, &ShadeUniform::new(UVec2::new(w, h), cell as f32, true, 1.0, Some(Vec3::new(towards.x * elevation.cos(), towards.y, elevation.sin())), f32::INFINITY));
    let side = (w as f64 * cell) as f32;
    let px = 128u32;
    let shot = |fast: bool| -> Image {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = fast as u32;
        // Dim enough that sunlit sand stays below white without tone mapping.
        let sun = render::sun(20.0, 0.0, 4_000.0);
        let camera = top_down(side);
        still_frame(&p, &bed, look, sun, UVec2::splat(px), camera)
    };
    let (fast, hq) = (shot(true), shot(false));
    keep(&fast, "self_shadow_fast.png");
    keep(&hq, "self_shadow_hq.png");
    let lum = luminance(&fast);
    let mut sorted = lum.clone();
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    let (mut both, mut dark_n, mut mask_n) = (0usize, 0usize, 0usize);
    for row in 0..px {
        for col in 0..px {
            let (i, j) = (col * w / px, row * h / px);
            let dark = lum[(row * px + col) as usize] < 0.5 * median;
            let shadowed = cpu[(j * w + i) as usize][0] < 0.5;
            dark_n += dark as usize;
            mask_n += shadowed as usize;
            both += (dark && shadowed) as usize;
        }
    }
    let lum_hq = luminance(&hq);
    let diff = lum.iter().zip(&lum_hq).map(|(a, b)| (a - b).abs() as f64).sum::<f64>() / lum.len() as f64;
    let mean = lum.iter().map(|&v| v as f64).sum::<f64>() / lum.len() as f64;
    println!(
        "    {mask_n} px in the CPU horizon's shadow, {dark_n} dark px, {both} both ({:.0} % / {:.0} %); mean |fast − PBR| {diff:.4} (mean {mean:.3})",
        100.0 * both as f64 / mask_n.max(1) as f64,
        100.0 * both as f64 / dark_n.max(1) as f64
    );
    assert!(mask_n > 500, "the bed casts too little shadow to test: {mask_n} px");
    assert!(both as f64 > 0.8 * mask_n as f64 && both as f64 > 0.8 * dark_n as f64, "dark pixels and the CPU horizon mask disagree: {both} of {mask_n} / {dark_n}");
    // Issue 15 item 2: both looks light the sand's diffuse alike, so they differ only by the
    // shadow map and the PBR specular.
    assert!(diff < 0.05, "the fast and PBR looks disagree: mean |Δ luminance| {diff:.4} (mean {mean:.3})");
}

/// Isolated bright pixels: brighter than 1.5 × each of their 8 neighbours and the median.
fn glint_pixels(img: &Image) -> (Vec<bool>, usize) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let lum = luminance(img);
    let data = img.data.as_ref().unwrap();
    // Not the (blue) clear colour: sand, and glints saturated to white.
    let sand: Vec<bool> = data.chunks_exact(4).map(|p| (p[2] as i32) < p[0] as i32 + 40).collect();
    let mut sorted: Vec<f32> = lum.iter().zip(&sand).filter(|(_, s)| **s).map(|(l, _)| *l).collect();
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    let mut g = vec![false; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let l = lum[i];
            if !sand[i] || l < 1.5 * median {
                continue;
            }
            g[i] = (-1i64..=1).all(|dy| (-1i64..=1).all(|dx| (dx, dy) == (0, 0) || l > 1.5 * lum[((y as i64 + dy) as usize) * w + (x as i64 + dx) as usize]));
        }
    }
    (g, sorted.len())
}

/// Issue 15 item 5: glints. A smooth bed under a 20° sun shining towards the camera (the
/// half-vector near the bed's normal over the view): isolated bright pixels are 0.05–0.5 %
/// of the sand pixels, ≥ 70 % of them are still there (within a pixel) after a quarter-pixel
/// camera shift, and with the sun behind the camera (the half-vector 60° off the normal) they
/// are ≥ 3× rarer.
pub fn glints_sparkle_hold_still_and_follow_the_half_vector() {
    let (p, bed) = still_field(128, 128, 0.005, 0.02, |_, _| 0.0);
    let size = UVec2::new(320, 180);
    // (glint mask, sand pixels) for a sun at `azimuth` and the camera raised by `dy` m.
    let shot = |azimuth: f32, dy: f32| -> (Vec<bool>, usize, Image) {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = 1;
        let img = still_frame(&p, &bed, look, render::sun(20.0, azimuth, 15_000.0), size, Transform::from_xyz(0.32, 0.3 + dy, 0.95).looking_at(Vec3::new(0.32, 0.0, 0.3), Vec3::Y));
        let (g, n) = glint_pixels(&img);
        (g, n, img)
    };
    // A quarter of a pixel at the view's centre (0.9 m away, 45° vertical field of view).
    let quarter = 0.25 * 2.0 * 0.3f32.hypot(0.65) * (std::f32::consts::FRAC_PI_4 / 2.0).tan() / size.y as f32;
    let (a, n, img) = shot(90.0, 0.0);
    let (b, _, _) = shot(90.0, quarter);
    let (back, n_back, img_back) = shot(-90.0, 0.0);
    keep(&img, "glints_front.png");
    keep(&img_back, "glints_back.png");
    let count = |g: &[bool]| g.iter().filter(|&&x| x).count();
    let iw = size.x as usize;
    let kept = (0..a.len()).filter(|&i| a[i] && (-1i64..=1).any(|dy| (-1i64..=1).any(|dx| b.get((i as i64 + dy * iw as i64 + dx) as usize) == Some(&true)))).count();
    let (fa, fb) = (count(&a) as f64 / n as f64, count(&back) as f64 / n_back as f64);
    println!("    glints: {} of {n} sand px ({:.3} %), {kept} still there after a quarter-pixel shift ({:.0} %); sun behind the camera: {:.3} %", count(&a), 100.0 * fa, 100.0 * kept as f64 / count(&a).max(1) as f64, 100.0 * fb);
    assert!((0.0005..=0.005).contains(&fa), "glints cover {:.3} % of the sand, want 0.05–0.5 %", 100.0 * fa);
    assert!(kept as f64 >= 0.7 * count(&a) as f64, "glints do not hold still: {kept} of {}", count(&a));
    assert!(fa >= 3.0 * fb, "glints do not follow the half-vector: {:.3} % vs {:.3} % with the sun behind", 100.0 * fa, 100.0 * fb);
}

/// Issue 15 item 4: normals prefiltered by the pixel's footprint. Ripples of 4 cells (1 cm
/// on 2.5 mm cells, 0.4 mm high, crests at 30° to the view) seen at a grazing angle, so far
/// pixels cover many ripples: with the slope pyramid the frame changes less under a
/// half-pixel camera shift, and the far third of the bed carries less pixel-to-pixel
/// (high-frequency) energy, than with the cell-level normals.
pub fn distant_normals_are_prefiltered() {
    let (p, bed) = still_field(256, 256, 0.0025, 0.02, |i, j| {
        let (x, y) = (i as f64 * 0.0025, j as f64 * 0.0025);
        0.0002 * ((x * 30f64.to_radians().cos() + y * 30f64.to_radians().sin()) * std::f64::consts::TAU / 0.01).sin()
    });
    let size = UVec2::new(320, 180);
    // The view's centre 0.9 m away, 45° vertical field of view.
    let half_px = 0.5 * 2.0 * 0.15f32.hypot(0.9) * (std::f32::consts::FRAC_PI_4 / 2.0).tan() / size.y as f32;
    let shot = |prefilter: u32, dy: f32| -> Image {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = 1;
        look.terrain_look.glint_strength = 0.0;
        look.terrain_look.normal_scale = 3.0;
        look.terrain_look.normal_prefilter = prefilter;
        still_frame(&p, &bed, look, render::sun(15.0, 0.0, 8_000.0), size, Transform::from_xyz(0.32, 0.15 + dy, 1.2).looking_at(Vec3::new(0.32, 0.0, 0.3), Vec3::Y))
    };
    let iw = size.x as usize;
    // (mean |Δ| under the shift, far-third high-frequency energy) over sand pixels.
    let measure = |a: &Image, b: &Image| -> (f64, f64) {
        let sand: Vec<bool> = a.data.as_ref().unwrap().chunks_exact(4).map(|p| (p[2] as i32) < p[0] as i32 + 40).collect();
        let (la, lb) = (luminance(a), luminance(b));
        let idx: Vec<usize> = (0..la.len()).filter(|&i| sand[i]).collect();
        let jitter = idx.iter().map(|&i| (la[i] - lb[i]).abs() as f64).sum::<f64>() / idx.len() as f64;
        let (top, bottom) = (idx.iter().map(|i| i / iw).min().unwrap(), idx.iter().map(|i| i / iw).max().unwrap());
        let far_end = top + (bottom - top) / 3;
        let far: Vec<usize> = idx.iter().copied().filter(|&i| i / iw <= far_end && i % iw + 1 < iw && sand[i + 1] && i + iw < la.len() && sand[i + iw]).collect();
        let hf = far.iter().map(|&i| ((la[i + 1] - la[i]).powi(2) + (la[i + iw] - la[i]).powi(2)) as f64).sum::<f64>() / far.len().max(1) as f64;
        (jitter, hf)
    };
    let (on, on_shift) = (shot(1, 0.0), shot(1, half_px));
    let (off, off_shift) = (shot(0, 0.0), shot(0, half_px));
    keep(&on, "prefilter_on.png");
    keep(&off, "prefilter_off.png");
    let ((j_on, hf_on), (j_off, hf_off)) = (measure(&on, &on_shift), measure(&off, &off_shift));
    println!("    half-pixel shift changes {j_off:.4} → {j_on:.4} (mean |Δ lum|); far-third high-frequency energy {hf_off:.6} → {hf_on:.6}");
    assert!(j_on < 0.8 * j_off, "prefiltering does not steady the frame: {j_off:.4} → {j_on:.4}");
    assert!(hf_on < 0.7 * hf_off, "prefiltering leaves the far field noisy: {hf_off:.6} → {hf_on:.6}");
}

/// Pearson correlation of two equally long series.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt().max(1e-30)
}

/// Mean luminance of the sand in a frame (non-clear pixels) and its local contrast: the mean
/// |difference| between horizontally and vertically neighbouring sand pixels over the local
/// mean, i.e. how strongly the relief's detail reads (a smooth gradient across the frame, as
/// a haze thickening with distance makes, adds almost nothing to it).
fn sand_contrast(img: &Image) -> (f64, f64) {
    let lum = luminance(img);
    let data = img.data.as_ref().expect("captured image has data");
    let w = img.width() as usize;
    let sand = |i: usize| data[4 * i] > data[4 * i + 2];
    let (mut sum, mut n, mut local, mut m) = (0.0f64, 0usize, 0.0f64, 0usize);
    for i in 0..lum.len() {
        if !sand(i) {
            continue;
        }
        sum += lum[i] as f64;
        n += 1;
        for j in [i + 1, i + w] {
            if j < lum.len() && (j != i + 1 || j % w != 0) && sand(j) {
                let mean = 0.5 * (lum[i] + lum[j]) as f64;
                local += (lum[i] - lum[j]).abs() as f64 / mean.max(1e-6);
                m += 1;
            }
        }
    }
    (sum / n.max(1) as f64, local / m.max(1) as f64)
}

/// Issue 15 item 7: the saltation haze. A paused flight over a strip (u* = 0.45 m/s) half
/// sand, half bare bedrock, so the grains in flight are spread unevenly: (1) the haze pass's optical
/// depth per tile, drawn unlit by the airborne overlay one pixel per tile, equals the CPU twin
/// `render::haze::haze_tiles` of the pool read back; (2) lit from a 60° sun (little relief
/// shading) and seen from straight above, the change the haze makes to each pixel follows
/// that depth (|r| ≥ 0.9 over the sand and over the bedrock apart); (3) under a 15° sun, seen
/// obliquely, it lowers the bed's local contrast (5–50 %: τ/μ ≈ 0.2 here).
pub fn saltation_haze_follows_the_grains_in_flight() {
    use bevy_aeolian::plugin::{SandParticles, SandReadbackRequest};
    use bevy_aeolian::render::haze::{haze_tiles, HazeUniform};
    let (w, h, cell) = (128u32, 32u32, 0.01f64);
    let mut p = SandParams { width: w, height: h, cell_size_m: cell, friction_velocity_m_s: 0.45, max_particles: 65536, ..Default::default() };
    p.advanced.sand_quantum_m = 8e-6;
    let mut bed = SandBed::uniform(w, h, (0.02 / p.advanced.sand_quantum_m) as i32);
    for (i, s) in bed.sand_q.iter_mut().enumerate() {
        if (i as u32 % w) < w / 2 {
            *s = 0;
        }
    }
    let field = SandField { params: p.clone(), initial_bed: bed };
    let mut app = render_app(20);
    let mut look = SandRenderSettings { particles: false, haze_smoothing_s: 0.0, ..Default::default() };
    look.terrain_look.albedo_variation = 0.0;
    look.terrain_look.fast_lighting = 1;
    look.terrain_look.glint_strength = 0.0;
    // The look's other per-pixel modulations off, so the bed under the haze is one colour:
    // the fresh-deposit lightness follows the bed's recent change, which the grains in flight
    // drive, and would otherwise enter the change the haze makes (r over the sand −0.90
    // with it, −0.94 without).
    look.terrain_look.fresh_lightness = 0.0;
    app.insert_resource(look.clone());
    app.insert_resource(ClearColor(LOOK_CLEAR));
    let status = headless::start(&mut app, field.clone());
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    let sun = app.world_mut().spawn(render::sun(60.0, 0.0, 4_000.0)).id();
    headless::run_steps(&mut app, 600, |_| {}).unwrap();
    app.world_mut().resource_mut::<bevy_aeolian::clock::SandClock>().paused = true;
    headless::field_component_mut::<SandReadbackRequest>(&mut app).unwrap().particles = true;
    assert!(headless::frames_until(&mut app, 30, |a| headless::field_component::<SandParticles>(a).is_some_and(|s| !s.particles.is_empty())), "no particle readback");
    let pool = headless::field_component::<SandParticles>(&app).unwrap().particles.clone();
    let u = HazeUniform::new(&field, pool.len() as u32, look.haze_tile_cells, 1.0);
    let (counts, twin) = haze_tiles(&pool, &u, None);
    let airborne: u32 = counts.iter().sum();
    let max_tau = twin.iter().cloned().fold(0.0f32, f32::max) as f64;
    // The haze varies along the strip (the bedrock lets grains through, the sand catches them).
    let quarter = |q: u32| -> f64 { (0..u.tiles.y).flat_map(|ty| (q * u.tiles.x / 4..(q + 1) * u.tiles.x / 4).map(move |tx| (tx, ty))).map(|(tx, ty)| twin[(ty * u.tiles.x + tx) as usize] as f64).sum::<f64>() };
    let q: Vec<f64> = (0..4).map(quarter).collect();
    println!("    {airborne} grains in flight; twin depth max {max_tau:.4}, per quarter of the strip {:.3} {:.3} (bedrock) {:.3} {:.3} (sand)", q[0], q[1], q[2], q[3]);
    let (qmin, qmax) = q.iter().fold((f64::MAX, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(airborne > 2000 && qmax > 1.3 * qmin, "too few grains, or too even a haze, to test");

    // (1) The pass against its twin: top-down, orthographic, one pixel per tile centre.
    let (side_x, side_y) = ((w as f64 * cell) as f32, (h as f64 * cell) as f32);
    let top = |px: UVec2| {
        (
            Projection::Orthographic(OrthographicProjection { scaling_mode: ScalingMode::Fixed { width: side_x, height: side_y }, ..OrthographicProjection::default_3d() }),
            Tonemapping::None,
            DebandDither::Disabled,
            Transform::from_xyz(side_x / 2.0, 1.0, side_y / 2.0).looking_at(Vec3::new(side_x / 2.0, 0.0, side_y / 2.0), Vec3::NEG_Z),
            px,
        )
    };
    // A camera (projection, tone mapping, dither, pose, image size) for one frame.
    let shoot = |app: &mut App, camera: (Projection, Tonemapping, DebandDither, Transform, UVec2)| -> Image {
        let target = headless::image_target(app, camera.4);
        let cam = app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), camera.0, camera.1, camera.2, camera.3)).id();
        let img = headless::capture(app, &target).unwrap();
        app.world_mut().despawn(cam);
        img
    };
    let range = (1.25 * max_tau) as f32;
    {
        let mut s = app.world_mut().resource_mut::<SandRenderSettings>();
        s.overlay = SandOverlay::AirborneDepth;
        s.overlay_range_m = Some(Vec2::new(0.0, range));
    }
    let tiles_px = u.tiles;
    let overlay = shoot(&mut app, top(tiles_px));
    keep(&overlay, "haze_overlay.png");
    let data = overlay.data.as_ref().unwrap();
    let mut worst = 0.0f64;
    for ty in 0..u.tiles.y {
        for tx in 0..u.tiles.x {
            let g = srgb_to_linear(data[((ty * tiles_px.x + tx) * 4) as usize]) as f64;
            let want = (twin[(ty * u.tiles.x + tx) as usize] / range).clamp(0.0, 1.0) as f64;
            worst = worst.max((g - want).abs());
        }
    }
    println!("    overlay vs twin: largest |Δ| {worst:.4} of the range");
    // 8-bit sRGB steps are ≤ 0.0085 in linear terms, and the depth is f16 (≤ 0.05 %).
    assert!(worst < 0.01, "haze pass and CPU twin disagree by {worst:.4} of the range");

    // (2) Lit, from above: the haze's change per pixel follows the depth.
    let lit = |app: &mut App, strength: f32, camera| -> Image {
        {
            let mut s = app.world_mut().resource_mut::<SandRenderSettings>();
            s.overlay = SandOverlay::None;
            s.overlay_range_m = None;
            s.terrain_look.haze_strength = strength;
        }
        shoot(app, camera)
    };
    let (on, off) = (lit(&mut app, 1.0, top(tiles_px)), lit(&mut app, 0.0, top(tiles_px)));
    let change: Vec<f64> = luminance(&on).iter().zip(&luminance(&off)).map(|(a, b)| (a - b) as f64).collect();
    let depth: Vec<f64> = twin.iter().map(|&t| t as f64).collect();
    // Over the sand and over the bedrock apart: the grains' light against the bed's differs
    // with the bed's albedo (over dark bedrock the haze brightens, over sand it dims).
    let half = |sand: bool| -> (Vec<f64>, Vec<f64>) {
        (0..change.len()).filter(|&i| ((i as u32 % u.tiles.x) >= u.tiles.x / 2) == sand).map(|i| (change[i], depth[i])).unzip()
    };
    for (name, sand) in [("sand", true), ("bedrock", false)] {
        let (c, d) = half(sand);
        let r = correlation(&c, &d);
        println!("    from above, over the {name}: mean luminance change {:+.4}, correlation with the depth {r:+.3}", c.iter().sum::<f64>() / c.len() as f64);
        assert!(r.abs() >= 0.9, "over the {name} the haze's change does not follow the grains in flight: r = {r:.3}");
    }

    // (3) Obliquely (30° down) under a low sun, the bed's contrast drops.
    app.world_mut().despawn(sun);
    app.world_mut().spawn(render::sun(15.0, 0.0, 4_000.0));
    // The sand half, filling the frame.
    let oblique = || (Projection::default(), Tonemapping::None, DebandDither::Disabled, Transform::from_xyz(0.96, 0.2, 0.55).looking_at(Vec3::new(0.96, 0.0, 0.12), Vec3::Y), UVec2::new(320, 180));
    // The sky and the shade pass follow the new sun a frame later.
    for _ in 0..3 {
        headless::frame(&mut app);
    }
    let (on, off) = (lit(&mut app, 1.0, oblique()), lit(&mut app, 0.0, oblique()));
    keep(&on, "haze_on.png");
    keep(&off, "haze_off.png");
    let ((m_on, c_on), (m_off, c_off)) = (sand_contrast(&on), sand_contrast(&off));
    let mean_tau = depth.iter().sum::<f64>() / depth.len() as f64;
    let drop = 1.0 - c_on / c_off;
    println!("    oblique: mean {m_off:.4} → {m_on:.4}, local contrast {c_off:.4} → {c_on:.4} ({:.1} % lower); mean vertical depth {mean_tau:.4}", 100.0 * drop);
    // The veil of a layer this thick (τ/μ ≈ 0.2) takes a fifth of the relief's detail.
    assert!((0.05..=0.5).contains(&drop), "the haze changes the bed's local contrast by {:.1} %: {c_off:.4} → {c_on:.4}", 100.0 * drop);
}

/// The terrain mesh's level of detail (`render::lod`: chunks of their own levels, edges
/// snapped to the coarser neighbour's vertices) draws fewer triangles only where that cannot be seen: its contract is a
/// height error of at most 1 px, so the frame it draws must differ from the finest mesh's by
/// no more than the finest frame differs from itself under a one-pixel camera move (mean
/// |Δ luminance| and pixels off by > 3 %; that the chunks' mesh has no cracks is the unit
/// test `render::terrain::tests::chunked_mesh_is_watertight`). From one oblique camera (the bed's near edge ~0.4 m away): 1 mm
/// ripples take ≥ 16× fewer quads than the finest mesh; 5 cm hills with a 2 cm block keep
/// the finest mesh where they are nearest; and the hills forced through one segment differ
/// ≥ 5× more than the level of detail's frame — the comparison sees a mesh that is too coarse.
pub fn terrain_level_of_detail_keeps_the_picture() {
    let ripples = still_field(128, 128, 0.005, 0.02, |i, _| 0.001 * (i as f64 * 0.005 * std::f64::consts::TAU / 0.06).sin());
    let hills = still_field(128, 128, 0.01, 0.06, |i, j| {
        let (x, y) = (i as f64 * 0.01, j as f64 * 0.01);
        let block = if (60..64).contains(&i) && (40..44).contains(&j) { 0.02 } else { 0.0 };
        0.05 * (x * std::f64::consts::TAU / 0.64).sin() * (y * std::f64::consts::TAU / 0.64).cos() + block
    });
    let size = UVec2::new(240, 160);
    let shot = |(p, bed): &(SandParams, SandBed), tolerance: f32, max_segments: u32, lift_px: f32| -> (Image, UVec2, u32) {
        let mut look = SandRenderSettings::default();
        look.terrain_look.fast_lighting = 1;
        look.terrain_look.glint_strength = 0.0;
        look.max_screen_error_px = tolerance;
        look.max_mesh_segments = max_segments;
        let side = (p.width as f64 * p.cell_size_m) as f32;
        let (eye, at) = (Vec3::new(0.5 * side, 0.45 * side, 1.45 * side), Vec3::new(0.5 * side, 0.0, 0.45 * side));
        // `lift_px` pixels at the point looked at (45° vertical field of view, 160 px).
        let px = eye.distance(at) * 2.0 * (std::f32::consts::FRAC_PI_8).tan() / size.y as f32;
        let cam = Transform::from_translation(eye + Vec3::Y * lift_px * px).looking_at(at + Vec3::Y * lift_px * px, Vec3::Y);
        still_frame_with_mesh(p, bed, look, render::sun(20.0, 30.0, 15_000.0), size, cam, &[])
    };
    // (mean |Δ lum| / mean lum, fraction of pixels off by more than 3 % of the mean).
    let compare = |a: &Image, b: &Image| -> (f64, f64) {
        let (la, lb) = (luminance(a), luminance(b));
        let mean = la.iter().map(|&v| v as f64).sum::<f64>() / la.len() as f64;
        let diff: Vec<f64> = la.iter().zip(&lb).map(|(x, y)| (x - y).abs() as f64).collect();
        (diff.iter().sum::<f64>() / diff.len() as f64 / mean, diff.iter().filter(|&&d| d > 0.03 * mean).count() as f64 / diff.len() as f64)
    };
    for (name, bed, coarse) in [("ripples", &ripples, true), ("hills", &hills, false)] {
        let (finest, s_finest, q_finest) = shot(bed, 0.0, 512, 0.0);
        let (moved, _, _) = shot(bed, 0.0, 512, 1.0);
        let (lod, s_lod, q_lod) = shot(bed, 1.0, 512, 0.0);
        keep(&lod, &format!("lod_{name}.png"));
        let (mean, off) = compare(&lod, &finest);
        let (mean_moved, off_moved) = compare(&moved, &finest);
        println!("    {name}: {q_finest} → {q_lod} quads (finest part {} → {} segments); against the finest frame: mean |Δ lum| {mean:.4} of the mean, {off:.4} of pixels off by > 3 % (one-pixel camera move: {mean_moved:.4}, {off_moved:.4})", s_finest.x, s_lod.x);
        assert!(s_finest == UVec2::splat(128) && q_finest == 128 * 128, "{name}: without the level of detail, one vertex per cell");
        if coarse {
            assert!(q_lod * 16 <= q_finest, "{name}: 1 mm ripples seen from 0.4 m should take ≥ 16× fewer quads, got {q_lod}");
        } else {
            assert!(s_lod.x >= 64, "{name}: 5 cm hills need a fine mesh where they are nearest, got {s_lod}");
        }
        assert!(mean <= mean_moved && off <= off_moved, "{name}: the coarser mesh changes the picture more than a one-pixel camera move: mean {mean:.4} vs {mean_moved:.4}, {off:.4} vs {off_moved:.4} of pixels");
        if !coarse {
            let (flat, _, _) = shot(bed, 0.0, 1, 0.0);
            let (mean_flat, _) = compare(&flat, &finest);
            println!("    {name} through one segment: mean |Δ lum| {mean_flat:.4} of the mean");
            assert!(mean_flat > 5.0 * mean.max(0.001), "{name}: one segment should show ({mean_flat:.4} vs {mean:.4}): the comparison cannot see a wrong mesh");
        }
    }
}

/// The level of detail follows the bed when it is edited: a settled ripple bed is drawn with
/// few quads; sand added in a 4 cm hill makes the errors unknown, so the next frames draw the
/// finest mesh; fresh copies of the bed are asked for at once, and within 30 frames the
/// terrain is coarse again except around the hill, whose chunk is finer than before.
pub fn terrain_level_of_detail_follows_edits() {
    use bevy_aeolian::edits::{SandEdit, SandEditKind};
    use bevy_aeolian::render::lod::SandTerrainLod;
    let (p, bed) = still_field(128, 128, 0.005, 0.02, |i, _| 0.001 * (i as f64 * 0.005 * std::f64::consts::TAU / 0.06).sin());
    let mut app = render_app(1);
    app.insert_resource(SandRenderSettings { particles: false, ..Default::default() });
    let status = headless::start(&mut app, SandField { params: p.clone(), initial_bed: bed });
    assert!(matches!(status, SandStatus::Running { .. }), "{status:?}");
    wait_for_terrain(&mut app);
    let target = headless::image_target(&mut app, UVec2::new(240, 160));
    app.world_mut().spawn((Camera3d::default(), headless::image_render_target(&target), Transform::from_xyz(0.32, 0.29, 0.93).looking_at(Vec3::new(0.32, 0.0, 0.29), Vec3::Y)));
    let mesh = |app: &mut App| -> (u32, Vec<UVec2>) {
        let (t, lod) = app.world_mut().query::<(&SandTerrain, &SandTerrainLod)>().iter(app.world()).next().map(|(t, l)| (t.clone(), l.clone())).expect("a terrain");
        (t.quads, lod.levels())
    };
    let settled = headless::frames_until(&mut app, 40, |a| a.world().iter_entities().any(|e| e.get::<SandTerrain>().is_some_and(|t| t.quads > 0 && t.quads * 16 <= 128 * 128)));
    let (before, levels_before) = mesh(&mut app);
    assert!(settled, "the ripple bed never took a coarse mesh: {before} quads");
    // The hill's chunk: cells 64..96 (x) × 32..64 (z) of the 4 × 4 chunks.
    let hill = (0.4f32, 0.24f32);
    let chunk = (hill.1 / 0.005) as usize / 32 * 4 + (hill.0 / 0.005) as usize / 32;
    app.world_mut().write_message(SandEdit { field: None, kind: SandEditKind::Add { center: Vec3::new(hill.0, 0.0, hill.1), radius_m: 0.04, depth_m: 0.02 } });
    headless::frame(&mut app);
    headless::frame(&mut app);
    let (during, _) = mesh(&mut app);
    let mut frames = 0;
    let back = loop {
        headless::frame(&mut app);
        frames += 1;
        let (q, levels) = mesh(&mut app);
        if q * 4 <= 128 * 128 && levels[chunk].x > levels_before[chunk].x {
            break Some((q, levels));
        }
        if frames >= 30 {
            break None;
        }
    };
    println!("    quads: settled {before}, after the edit {during}, {frames} frames later {:?}", back.as_ref().map(|b| b.0));
    assert_eq!(during, 128 * 128, "right after an edit the errors are unknown: the finest mesh");
    let (_, levels) = back.unwrap_or_else(|| panic!("no coarse mesh again within 30 frames after the edit: {:?}", mesh(&mut app)));
    println!("    the hill's chunk: {} → {} segments", levels_before[chunk].x, levels[chunk].x);
}
