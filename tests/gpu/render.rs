//! Rendering on the GPU (lavapipe in CI): the terrain material displaces the grid by the
//! simulated heights, the lit terrain shows the relief, and streaks draw the airborne grains.

use aeolian_model::*;
use bevy::camera::{OrthographicProjection, Projection, ScalingMode};
use bevy::core_pipeline::tonemapping::{DebandDither, Tonemapping};
use bevy::prelude::*;
use bevy_aeolian::headless::{self, HeadlessOptions};
use bevy_aeolian::plugin::{SandField, SandStatus};
use bevy_aeolian::render::{self, SandOverlay, SandRenderSettings, SandTerrain};

fn render_app(substeps: u32) -> App {
    headless::build_app(&HeadlessOptions { substeps_per_frame: substeps, log: std::env::var_os("AEOLIAN_LOG").is_some(), render: true, ..Default::default() }).unwrap_or_else(|e| panic!("{e}"))
}

fn srgb_to_linear(b: u8) -> f32 {
    let c = b as f32 / 255.0;
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Linear luminance per pixel.
fn luminance(img: &Image) -> Vec<f32> {
    let data = img.data.as_ref().expect("captured image has data");
    data.chunks_exact(4).map(|p| 0.2126 * srgb_to_linear(p[0]) + 0.7152 * srgb_to_linear(p[1]) + 0.0722 * srgb_to_linear(p[2])).collect()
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
    app.world_mut().spawn((
        Camera3d::default(),
        headless::image_render_target(&target),
        Projection::Orthographic(OrthographicProjection { scaling_mode: ScalingMode::Fixed { width: side, height: side }, ..OrthographicProjection::default_3d() }),
        Tonemapping::None,
        DebandDither::Disabled,
        // Looking down −y with screen-up = −z: column → +x, row → +z.
        Transform::from_xyz(side / 2.0, 1.0, side / 2.0).looking_at(Vec3::new(side / 2.0, 0.0, side / 2.0), Vec3::NEG_Z),
    ));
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
/// shows terrain (not the clear colour), the shading varies across the relief far more than
/// on a flat bed seen the same way, and with particles on it differs from the same frame
/// with particles off.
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
    let changed = a.iter().zip(&b).filter(|(x, y)| (0..3).any(|k| (x[k] - y[k]).abs() > 6)).count();
    println!("    terrain covers {:.0} % of the image; shading rel. std {:.3} (rippled) vs {:.3} (flat); {changed} px differ with streaks", terrain_frac * 100.0, s_ripple, s_flat);
    assert!(terrain_frac > 0.5, "terrain not visible: {:.1} % non-clear pixels", terrain_frac * 100.0);
    assert!(s_ripple > 0.05 && s_ripple > 3.0 * s_flat, "shading does not follow the relief: {s_ripple} vs flat {s_flat}");
    assert!(changed > 30, "streaks change only {changed} pixels");
}
