// Sand terrain: an extension of StandardMaterial (render/terrain.rs). The vertex shader
// displaces a flat grid by the simulation's render field (gpu.rs FIELD_FORMAT: surface m,
// sand depth m, wind factor, recent change m; one texel per cell, periodic) and rebuilds the
// normal from height differences (the bilinear quad's gradient, again per fragment; the
// normals may exaggerate the relief beyond the displacement, `normal_scale`); the same vertex
// function serves the prepass, so shadow maps and depth see the displaced surface. The
// fragment shader picks the albedo (sand with a little grain-scale variation, bedrock where
// the sand is stripped, overlays) and lights it in both looks with Oren–Nayar diffuse, a sky
// hemisphere and the bounce from the lit sand around (`sun_on_sand`, `sky_and_bounce`); the
// PBR look adds Bevy's shadow map and specular (with the sky term off it is Bevy's lighting).

#import bevy_pbr::{
    mesh_functions,
    view_transformations::position_world_to_clip,
}
#ifdef PREPASS_PIPELINE
// Prepass and shadows: only the vertex stage is ours (StandardMaterial's prepass fragment).
#import bevy_pbr::prepass_io::VertexOutput
#else
#import bevy_aeolian::grain_light::{grain_light, sky_and_bounce, slant}
#import bevy_pbr::{
    forward_io::{VertexOutput, FragmentOutput},
    mesh_types::MESH_FLAGS_SHADOW_RECEIVER_BIT,
    mesh_view_bindings::{lights, view},
    mesh_view_types::DIRECTIONAL_LIGHT_FLAGS_SHADOWS_ENABLED_BIT,
    pbr_fragment::pbr_input_from_standard_material,
    pbr_functions::{alpha_discard, apply_pbr_lighting, main_pass_post_lighting_processing},
    pbr_types::PbrInput,
    shadows::fetch_directional_shadow,
}
#endif

// render/terrain.rs SandTerrainUniform (same field order).
struct SandTerrain {
    sand_albedo: vec4<f32>,
    bedrock_albedo: vec4<f32>,
    cells: vec2<u32>,
    cell_size_m: f32,
    vertical_scale: f32,
    overlay: u32,
    overlay_strength: f32,
    overlay_range: vec2<f32>,
    bedrock_reveal_m: f32,
    albedo_variation: f32,
    fast_lighting: u32,
    fragment_normals: u32,
    sky_illuminance: vec4<f32>,
    normal_scale: f32,
    diffuse_roughness: f32,
    grain_diameter_m: f32,
    glint_strength: f32,
    glint_facet_roughness: f32,
    normal_prefilter: u32,
    fresh_lightness: f32,
    fresh_renewal_s: f32,
    change_tau_s: f32,
    haze_strength: f32,
    haze_tiles: vec2<u32>,
    haze_tile_cells: u32,
}

@group(#{MATERIAL_BIND_GROUP}) @binding(100) var<uniform> terrain: SandTerrain;
@group(#{MATERIAL_BIND_GROUP}) @binding(101) var field_tex: texture_2d<f32>;
@group(#{MATERIAL_BIND_GROUP}) @binding(102) var roughness_tex: texture_2d<f32>;
// render/shade.rs: per cell r = sun visibility (self-shadow), g = sky visibility.
@group(#{MATERIAL_BIND_GROUP}) @binding(103) var shade_tex: texture_2d<f32>;
@group(#{MATERIAL_BIND_GROUP}) @binding(104) var shade_sampler: sampler;
// render/shade.rs: the slope pyramid (surface gradient per cell, then 2 × 2 means per mip).
@group(#{MATERIAL_BIND_GROUP}) @binding(105) var slope_pyramid: texture_2d<f32>;
@group(#{MATERIAL_BIND_GROUP}) @binding(106) var slope_sampler: sampler;
// render/haze.rs: per tile of haze_tile_cells² cells, r = vertical optical depth of the sand
// in flight.
@group(#{MATERIAL_BIND_GROUP}) @binding(107) var haze_tex: texture_2d<f32>;

// Overlay codes: SandOverlay::code (0 = none).
const OVERLAY_HEIGHT: u32 = 1u;
const OVERLAY_WIND: u32 = 2u;
const OVERLAY_CHANGE: u32 = 3u;
const OVERLAY_DEBUG_HEIGHT: u32 = 4u;
const OVERLAY_ROUGHNESS: u32 = 5u;
const OVERLAY_AIRBORNE: u32 = 6u;

// i wrapped into [0, n), the same as ((i % n) + n) % n: by compares for |i| within one
// period of the field (every lookup here), so the remainders — integer divisions, which
// lavapipe runs one lane at a time — are taken only past that.
fn wrap_cell(i: i32, n: i32) -> i32 {
    var r = i + select(0, n, i < 0) - select(0, n, i >= n);
    if (r < 0 || r >= n) {
        r = ((i % n) + n) % n;
    }
    return r;
}

fn texel(ix: i32, iy: i32) -> vec4<f32> {
    let x = wrap_cell(ix, i32(terrain.cells.x));
    let y = wrap_cell(iy, i32(terrain.cells.y));
    return textureLoad(field_tex, vec2<i32>(x, y), 0);
}

// The four texels around (x, z) (metres from the corner of cell (0, 0)) and the bilinear
// weights: cell centres are at (i + ½) c, the grid is periodic (passes::surface_bilinear).
struct Quad { t00: vec4<f32>, t10: vec4<f32>, t01: vec4<f32>, t11: vec4<f32>, w: vec2<f32> }

// The cell centre (i, j) at or below-left of (x, z), and the bilinear weights towards (i+1, j+1).
struct CellPos { i: i32, j: i32, t: vec2<f32> }

fn cell_pos(x: f32, z: f32) -> CellPos {
    let f = vec2<f32>(x, z) / terrain.cell_size_m - 0.5;
    let fl = floor(f);
    return CellPos(i32(fl.x), i32(fl.y), f - fl);
}

fn quad_at(x: f32, z: f32) -> Quad {
    let c = cell_pos(x, z);
    return Quad(texel(c.i, c.j), texel(c.i + 1, c.j), texel(c.i, c.j + 1), texel(c.i + 1, c.j + 1), c.t);
}

fn quad_value(p: Quad) -> vec4<f32> {
    return mix(mix(p.t00, p.t10, p.w.x), mix(p.t01, p.t11, p.w.x), p.w.y);
}

// Gradient of the (vertically scaled) surface: the bilinear quad's derivative, which at the
// cell corners, where the mesh's vertices are, is a centred difference.
fn quad_gradient(p: Quad) -> vec2<f32> {
    let s = terrain.vertical_scale * terrain.normal_scale / terrain.cell_size_m;
    let dx = mix(p.t10.x - p.t00.x, p.t11.x - p.t01.x, p.w.y);
    let dz = mix(p.t01.x - p.t00.x, p.t11.x - p.t10.x, p.w.x);
    return s * vec2<f32>(dx, dz);
}

// Centred-difference gradient at the centre of cell (i, j).
fn centre_gradient(i: i32, j: i32) -> vec2<f32> {
    let s = terrain.vertical_scale * terrain.normal_scale / (2.0 * terrain.cell_size_m);
    return s * vec2<f32>(texel(i + 1, j).x - texel(i - 1, j).x, texel(i, j + 1).x - texel(i, j - 1).x);
}

// Smooth gradient at (x, z): the centred differences of the four surrounding cell centres,
// interpolated bilinearly (12 texels). Used per fragment when the mesh is coarser than the
// grid, so ripples stay lit at the grid's resolution, as a normal map would.
fn smooth_gradient(x: f32, z: f32) -> vec2<f32> {
    let c = cell_pos(x, z);
    let a = mix(centre_gradient(c.i, c.j), centre_gradient(c.i + 1, c.j), c.t.x);
    let b = mix(centre_gradient(c.i, c.j + 1), centre_gradient(c.i + 1, c.j + 1), c.t.x);
    return mix(a, b, c.t.y);
}

// The relief's gradient for a pixel `lod` = log2(cells per pixel) > 0: the slope pyramid
// sampled trilinearly at lod (one sample), so the normal is the mean slope over the
// footprint (prefiltered); at lod = 0 it is smooth_gradient (bilinear centred differences).
fn prefiltered_gradient(uv: vec2<f32>, lod: f32) -> vec2<f32> {
    let s = terrain.vertical_scale * terrain.normal_scale / terrain.cell_size_m;
    return s * textureSampleLevel(slope_pyramid, slope_sampler, uv, lod).xy;
}

// Smooth value noise over cells (for the albedo variation).
fn value_noise(x: f32, z: f32, scale_cells: f32) -> f32 {
    let fx = x / (terrain.cell_size_m * scale_cells);
    let fy = z / (terrain.cell_size_m * scale_cells);
    let ix = floor(fx);
    let iy = floor(fy);
    let t = vec2<f32>(fx - ix, fy - iy);
    let u = t * t * (3.0 - 2.0 * t);
    let i = u32(i32(ix) + 100000);
    let j = u32(i32(iy) + 100000);
    let a = mix(hash2(i, j), hash2(i + 1u, j), u.x);
    let b = mix(hash2(i, j + 1u), hash2(i + 1u, j + 1u), u.x);
    return mix(a, b, u.y);
}

fn up_normal(g: vec2<f32>) -> vec3<f32> {
    return normalize(vec3<f32>(-g.x, 1.0, -g.y));
}

struct TerrainVertex {
    @builtin(instance_index) instance_index: u32,
    @location(0) position: vec3<f32>,
}

@vertex
fn vertex(v: TerrainVertex) -> VertexOutput {
    var out: VertexOutput;
    let world_from_local = mesh_functions::get_world_from_local(v.instance_index);
    let p = v.position;
    let c = terrain.cell_size_m;
    // Four loads per vertex: lavapipe (Mesa 22.3) crashed with the 20 of five separate
    // bilinear lookups.
    let quad = quad_at(p.x, p.z);
    let local = vec3<f32>(p.x, p.y + terrain.vertical_scale * quad_value(quad).x, p.z);
    let normal = up_normal(quad_gradient(quad));
    out.world_position = mesh_functions::mesh_position_local_to_world(world_from_local, vec4<f32>(local, 1.0));
    out.position = position_world_to_clip(out.world_position.xyz);
#ifdef PREPASS_PIPELINE
#ifdef UNCLIPPED_DEPTH_ORTHO_EMULATION
    out.unclipped_depth = out.position.z;
    out.position.z = min(out.position.z, 1.0);
#endif
#ifdef NORMAL_PREPASS_OR_DEFERRED_PREPASS
    out.world_normal = mesh_functions::mesh_normal_local_to_world(normal, v.instance_index);
#endif
#ifdef MOTION_VECTOR_PREPASS
    // The bed moves by grains per frame: no motion vectors worth the second field.
    out.previous_world_position = out.world_position;
#endif
#else
    out.world_normal = mesh_functions::mesh_normal_local_to_world(normal, v.instance_index);
#endif
#ifdef VERTEX_UVS_A
    out.uv = vec2<f32>(p.x / (f32(terrain.cells.x) * c), p.z / (f32(terrain.cells.y) * c));
#endif
#ifdef VERTEX_OUTPUT_INSTANCE_INDEX
    out.instance_index = v.instance_index;
#endif
#ifdef VISIBILITY_RANGE_DITHER
    out.visibility_range_dither = mesh_functions::get_visibility_range_dither_level(v.instance_index, world_from_local[3]);
#endif
    return out;
}

fn hash2(x: u32, y: u32) -> f32 {
    var h = x * 0x8da6b343u ^ y * 0xd8163841u;
    h = (h ^ (h >> 16u)) * 0x7feb352du;
    h = (h ^ (h >> 15u)) * 0x846ca68bu;
    h = h ^ (h >> 16u);
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

// A perceptual ramp (dark blue → teal → yellow → red) for the height overlay.
fn ramp(t: f32) -> vec3<f32> {
    let s = clamp(t, 0.0, 1.0);
    let c0 = vec3<f32>(0.05, 0.05, 0.35);
    let c1 = vec3<f32>(0.0, 0.55, 0.55);
    let c2 = vec3<f32>(0.95, 0.85, 0.1);
    let c3 = vec3<f32>(0.75, 0.05, 0.05);
    if (s < 0.333) { return mix(c0, c1, s * 3.0); }
    if (s < 0.667) { return mix(c1, c2, (s - 0.333) * 3.0); }
    return mix(c2, c3, (s - 0.667) * 3.0);
}

#ifndef PREPASS_PIPELINE
// Oren & Nayar (1994), the qualitative model: cos θi (A + B max(0, cos(φr − φi)) sin α tan β)
// with σ the facets' slope spread (rad; 0 = Lambert). Rough matte surfaces such as sand look
// flatter than Lambert and brighter towards the light (back-scatter). Written with
// s = l·v − (n·l)(n·v) = sin θi sin θr cos(φr − φi) and t = max(n·l, n·v) = cos β, so
// s / t = cos(φr − φi) sin α tan β without trigonometry.
fn oren_nayar(n: vec3<f32>, l: vec3<f32>, v: vec3<f32>, sigma: f32) -> f32 {
    let nl = dot(n, l);
    if (nl <= 0.0) { return 0.0; }
    let nv = clamp(dot(n, v), 0.0, 1.0);
    let s2 = sigma * sigma;
    let a = 1.0 - 0.5 * s2 / (s2 + 0.33);
    let b = 0.45 * s2 / (s2 + 0.09);
    let s = max(dot(l, v) - nl * nv, 0.0);
    let t = max(max(nl, nv), 1.0e-4);
    return nl * (a + b * s / t);
}

// Glints (issue 15 item 5): the sun reflected by single grain facets. The microfacet
// specular of quartz grains, D(h) F E_sun / (4 n·v) with D a Beckmann distribution of facet
// slopes (rms `glint_facet_roughness`), discretised over grains: a cell of 2^ℓ × 2^ℓ grains
// (ℓ from the pixel's footprint, two levels blended) holds k glinting grains, k ~ Poisson(λ)
// with λ = grains · D Ω_sun / (4 n·v), each filling 1/grains of the cell with the sun's
// radiance × F; the cells are about half a pixel, so a glint lights one pixel. The mean is the smooth specular lobe (a sheen far away); near, a few
// sparkles, fixed to the bed (hashed on field cells), so they hold still as the camera moves.
const SUN_SOLID_ANGLE: f32 = 6.8e-5;     // π (0.2666°)²: the sun's disc, sr
const QUARTZ_F0: f32 = 0.0457;           // ((1.544 − 1) / (1.544 + 1))², quartz n = 1.544

fn beckmann(nh: f32, sigma: f32) -> f32 {
    let c2 = max(nh * nh, 1.0e-4);
    let s2 = sigma * sigma;
    return exp(-(1.0 - c2) / (c2 * s2)) / (3.14159265 * s2 * c2 * c2);
}

fn hash3(x: u32, y: u32, z: u32) -> f32 {
    return hash2(x ^ (z * 0x9e3779b9u), y + z * 0x632be5abu);
}

// Radiance per unit of sun illuminance from the glints of level `level` at (x, z).
fn glint_level(x: f32, z: f32, level: f32, lambda_per_grain: f32, f: f32) -> f32 {
    let cell = terrain.grain_diameter_m * exp2(level);
    let c = floor(vec2<f32>(x, z) / cell);
    let grains = exp2(2.0 * level);
    let lambda = grains * lambda_per_grain;
    let u = hash3(u32(i32(c.x) + 1048576), u32(i32(c.y) + 1048576), u32(level));
    // Poisson(λ) by inversion (up to 8), its mean beyond.
    var k = lambda;
    if (lambda < 2.0) {
        var p = exp(-lambda);
        var cdf = p;
        k = 0.0;
        loop {
            if (u <= cdf || k >= 8.0) { break; }
            k += 1.0;
            p *= lambda / k;
            cdf += p;
        }
    }
    return k * f / (grains * SUN_SOLID_ANGLE);
}

fn glints(x: f32, z: f32, footprint: f32, n: vec3<f32>, v: vec3<f32>, l: vec3<f32>) -> f32 {
    let nl = dot(n, l);
    let nv = dot(n, v);
    if (nl <= 0.0 || nv <= 0.0 || terrain.glint_strength <= 0.0 || terrain.grain_diameter_m <= 0.0) { return 0.0; }
    let h = normalize(l + v);
    let vh = clamp(dot(v, h), 0.0, 1.0);
    let f = QUARTZ_F0 + (1.0 - QUARTZ_F0) * pow(1.0 - vh, 5.0);
    let lambda_per_grain = beckmann(dot(n, h), terrain.glint_facet_roughness) * SUN_SOLID_ANGLE / (4.0 * nv);
    // Glint cells about half the pixel's footprint: a glint lights one pixel, not a block.
    let lv = clamp(log2(max(0.5 * footprint, terrain.grain_diameter_m) / terrain.grain_diameter_m), 0.0, 20.0);
    let l0 = floor(lv);
    let t = lv - l0;
    let g = mix(glint_level(x, z, l0, lambda_per_grain, f), glint_level(x, z, l0 + 1.0, lambda_per_grain, f), t);
    return terrain.glint_strength * g;
}

// The saltation haze (issue 15 item 7; render/haze.rs): the vertical optical depth τ of the
// sand in flight over (x, z), bilinear between tile centres; 0 with no haze image bound.
fn airborne_depth(uv: vec2<f32>) -> f32 {
    if (terrain.haze_tiles.x == 0u || any(textureDimensions(haze_tex) != terrain.haze_tiles)) { return 0.0; }
    // The haze image spans tiles × tile_cells cells, which may overhang the grid.
    let span = vec2<f32>(terrain.haze_tiles * terrain.haze_tile_cells);
    return max(textureSampleLevel(haze_tex, shade_sampler, uv * vec2<f32>(terrain.cells) / span, 0.0).r, 0.0);
}

// Diffuse radiance per unit albedo that the grains in flight send down onto the bed from a
// sun of illuminance `sun` and elevation sine `up` that reaches the bed with `through`:
// they take (1 − through) of its horizontal illuminance and scatter the sand's albedo of it,
// half downward (exact for a horizontal beam, whatever the phase function, as the
// scattering is symmetric about the beam; the haze matters at low suns).
fn scattered_down(sun: vec3<f32>, up: f32, through: f32) -> vec3<f32> {
    return sun * max(up, 0.0) * (1.0 - through) * 0.5 * terrain.sand_albedo.rgb * (1.0 / 3.14159265);
}

// The directional lights on the sand, per unit albedo: each beam reaches the bed through the
// saltation layer (τ) and lights it with Oren–Nayar diffuse (`beam`, before the relief's
// horizon shadow; × Bevy's shadow map where `shadow_mapped`), and the grains' share of it
// comes down as diffuse light (`down`). Both looks light the sand's diffuse with this, so
// the lavapipe (fast) and real-GPU (PBR) pictures differ only by the shadow map and the
// PBR specular.
struct SunOnSand {
    beam: vec3<f32>,
    down: vec3<f32>,
}

fn sun_on_sand(pbr_input: PbrInput, tau: f32, shadow_mapped: bool) -> SunOnSand {
    var sun: SunOnSand;
    sun.beam = vec3<f32>(0.0);
    sun.down = vec3<f32>(0.0);
    // As apply_pbr_lighting picks the shadow cascade.
    let view_z = dot(vec4<f32>(view.view_from_world[0].z, view.view_from_world[1].z, view.view_from_world[2].z, view.view_from_world[3].z), pbr_input.world_position);
    for (var i = 0u; i < lights.n_directional_lights; i++) {
        let d = lights.directional_lights[i];
        let through = exp(-tau * slant(d.direction_to_light.y));
        var shadow = 1.0;
        if (shadow_mapped && (pbr_input.flags & MESH_FLAGS_SHADOW_RECEIVER_BIT) != 0u && (d.flags & DIRECTIONAL_LIGHT_FLAGS_SHADOWS_ENABLED_BIT) != 0u) {
            shadow = fetch_directional_shadow(i, pbr_input.world_position, pbr_input.world_normal, view_z, pbr_input.frag_coord.xy);
        }
        sun.beam += d.color.rgb * through * shadow * oren_nayar(pbr_input.N, d.direction_to_light, pbr_input.V, terrain.diffuse_roughness) * (1.0 / 3.14159265);
        sun.down += scattered_down(d.color.rgb, d.direction_to_light.y, through);
    }
    return sun;
}

@fragment
fn fragment(in: VertexOutput, @builtin(front_facing) is_front: bool) -> FragmentOutput {
#ifdef VERTEX_UVS_A
    let uv = in.uv;
#else
    let uv = vec2<f32>(0.0);
#endif
    let cells = vec2<f32>(terrain.cells);
    let x = uv.x * cells.x * terrain.cell_size_m;
    let z = uv.y * cells.y * terrain.cell_size_m;
    let quad = quad_at(x, z);
    let f = quad_value(quad);
    // The pixel's footprint on the bed, field metres (derivatives before any branch).
    let fw = fwidth(vec2<f32>(x, z));
    let footprint = max(fw.x, fw.y);

#ifdef SAND_OVERLAY
    if (terrain.overlay == OVERLAY_DEBUG_HEIGHT) {
        // Unlit: grey = (world y − lo) / (hi − lo), for checking the displacement.
        var dbg: FragmentOutput;
        let r = terrain.overlay_range;
        let g = clamp((in.world_position.y - r.x) / (r.y - r.x), 0.0, 1.0);
        dbg.color = vec4<f32>(g, g, g, 1.0);
        return dbg;
    }

    if (terrain.overlay == OVERLAY_AIRBORNE) {
        // Unlit: grey = τ / overlay_range.y (the depth itself, without haze_strength).
        var dbg: FragmentOutput;
        let g = clamp(airborne_depth(uv) / max(terrain.overlay_range.y, 1.0e-9), 0.0, 1.0);
        dbg.color = vec4<f32>(g, g, g, 1.0);
        return dbg;
    }
#endif
    let tau = terrain.haze_strength * airborne_depth(uv);

    var lit = in;
    // Cells per pixel, log2: the slope pyramid's level for the normal (0 at or under one). The
    // footprint of an oblique view is long in depth and short across: the geometric mean of
    // the two (an isotropic filter as wide as the longer axis would blur across).
    let lod = log2(max(sqrt(max(fw.x * fw.y, 0.0)) / terrain.cell_size_m, 1.0e-6));
    let pyramid_ready = all(textureDimensions(slope_pyramid) == terrain.cells);
    // The normal's source is a shader def (SandTerrainKey), not a branch on the uniform,
    // which lavapipe would run on both sides for every pixel.
#ifdef SAND_NORMALS_PYRAMID
    // At lod ≤ 0 the pyramid's level 0 sampled bilinearly is smooth_gradient (its texels
    // are the same centred differences, in f16): one sample instead of twelve loads. Until
    // the field's pyramid is bound (its first frames), the mesh's normals.
    if (pyramid_ready) {
        lit.world_normal = mesh_functions::mesh_normal_local_to_world(up_normal(prefiltered_gradient(uv, max(lod, 0.0))), in.instance_index);
    }
#else ifdef SAND_NORMALS_FRAGMENT
    lit.world_normal = mesh_functions::mesh_normal_local_to_world(up_normal(smooth_gradient(x, z)), in.instance_index);
#endif
    var pbr_input = pbr_input_from_standard_material(lit, is_front);
    // Smooth variation over ~3 and ~20 cells (no cell-sized blocks).
    let n = 0.5 * value_noise(x, z, 3.0) + 0.5 * value_noise(x + 17.0, z + 31.0, 20.0);
    var albedo = terrain.sand_albedo.rgb * (1.0 + terrain.albedo_variation * (n - 0.5));
    // Fresh deposits lighter, eroding sand darker: the recent change (m over the last
    // change_tau_s, smoothed over ≥ 4 × 4 cells by the slope pyramid) in grain layers per
    // renewal time — a surface that gains one grain layer every fresh_renewal_s reads fully
    // fresh — so migrating ripples show their lee faces as one moving field.
    if (terrain.fresh_lightness != 0.0 && pyramid_ready) {
        let change_m = 1.0e-6 * textureSampleLevel(slope_pyramid, slope_sampler, uv, max(lod, 2.0)).z;
        let layer_m = terrain.grain_diameter_m * terrain.change_tau_s / max(terrain.fresh_renewal_s, 1.0e-3);
        albedo = albedo * (1.0 + terrain.fresh_lightness * clamp(change_m / max(layer_m, 1.0e-12), -1.0, 1.0));
    }
    // Bedrock shows where less than bedrock_reveal_m of sand is left.
    let bare = 1.0 - smoothstep(0.0, terrain.bedrock_reveal_m, f.y);
    albedo = mix(albedo, terrain.bedrock_albedo.rgb, bare);
#ifdef SAND_OVERLAY
    let r = terrain.overlay_range;
    if (terrain.overlay == OVERLAY_HEIGHT) {
        albedo = mix(albedo, ramp((f.x - r.x) / (r.y - r.x)), terrain.overlay_strength);
    } else if (terrain.overlay == OVERLAY_WIND) {
        // Wind-speed factor: 1 (free stream) stays sand-coloured, sheltered cells turn blue.
        let shelter = clamp(1.0 - f.z, 0.0, 1.0);
        albedo = mix(albedo, mix(albedo, vec3<f32>(0.1, 0.25, 0.9), shelter), terrain.overlay_strength);
    } else if (terrain.overlay == OVERLAY_ROUGHNESS) {
        let dims = vec2<i32>(textureDimensions(roughness_tex));
        let c = clamp(vec2<i32>(floor(vec2<f32>(x, z) / terrain.cell_size_m)), vec2<i32>(0), dims - 1);
        let z0 = max(textureLoad(roughness_tex, c, 0).x, 1.0e-9);
        albedo = mix(albedo, ramp((log2(z0) * 0.30103 + 6.0) / 5.0), terrain.overlay_strength);
    } else if (terrain.overlay == OVERLAY_CHANGE) {
        // Recent change: deposition blue, erosion red, full colour at ±overlay_range.y.
        let t = clamp(f.w / max(r.y, 1.0e-9), -1.0, 1.0);
        var tint = vec3<f32>(0.15, 0.35, 0.95);
        if (t < 0.0) { tint = vec3<f32>(0.9, 0.15, 0.1); }
        albedo = mix(albedo, tint, abs(t) * terrain.overlay_strength);
    }
#endif
    pbr_input.material.base_color = vec4<f32>(albedo, 1.0);
    pbr_input.material.base_color = alpha_discard(pbr_input.material, pbr_input.material.base_color);

    var out: FragmentOutput;
    let sky_on = any(terrain.sky_illuminance.rgb > vec3<f32>(0.0));
    let nrm = pbr_input.N;
    // Self-shadow and sky visibility of the relief (render/shade.rs), cell centres at uv.
    let vis = textureSampleLevel(shade_tex, shade_sampler, uv, 0.0).rg;
#ifdef SAND_FAST_LIGHTING
    // A pipeline of its own (terrain.rs, SandTerrainKey), not a branch on the uniform: a
    // software renderer would run the untaken PBR loop below masked for every pixel.
    {
        // No shadow map: the relief's horizon shadows the sun (the software-renderer path,
        // SandTerrainUniform::fast_lighting, several times cheaper than the PBR loop).
        let sun = sun_on_sand(pbr_input, tau, false);
        // The relief shadows the sun's beam, not the grains' diffuse light.
        var light = sun.beam * vis.x + sun.down;
        if (sky_on) {
            light += sky_and_bounce(nrm, albedo, vis.y, terrain.sky_illuminance.rgb);
        } else {
            light += lights.ambient_color.rgb * vis.y;
        }
        out.color = vec4<f32>(albedo * light * view.exposure, 1.0);
    }
#else
    if (sky_on) {
        // The hemisphere replaces the scene's flat ambient on the sand, and the sand's
        // diffuse is the fast path's Oren–Nayar (shadow-mapped here): Bevy's PBR loop adds
        // only the specular, with the base colour black (no diffuse, no diffuse ambient; F0
        // comes from the reflectance for a dielectric). Its result is shadowed by the relief
        // too (the shadow map alone misses shading-only exaggeration) and dimmed by the
        // first light's path through the layer (PBR lights all suns as one here).
        let sun = sun_on_sand(pbr_input, tau, true);
        var specular_input = pbr_input;
        specular_input.material.base_color = vec4<f32>(0.0, 0.0, 0.0, 1.0);
        specular_input.diffuse_occlusion = vec3<f32>(0.0);
        out.color = apply_pbr_lighting(specular_input);
        var through = 1.0;
        if (lights.n_directional_lights > 0u) {
            through = exp(-tau * slant(lights.directional_lights[0].direction_to_light.y));
        }
        let diffuse = albedo * (sun.beam * vis.x + sun.down + sky_and_bounce(nrm, albedo, vis.y, terrain.sky_illuminance.rgb));
        out.color = vec4<f32>(out.color.rgb * vis.x * through + diffuse * view.exposure, out.color.a);
    } else {
        // No sky term: Bevy's own lighting (its diffuse and ambient), the ambient occluded
        // by the relief's sky visibility.
        pbr_input.diffuse_occlusion = vec3<f32>(vis.y);
        out.color = apply_pbr_lighting(pbr_input);
    }
#endif
    // Glints, shadowed like the sun (the mesh's world frame is the field's: rotation about
    // up only, so the bed's x, z and the light directions share it up to that rotation,
    // which the hash on field cells does not mind).
    var glint = vec3<f32>(0.0);
    if (terrain.overlay == 0u) {
        for (var i = 0u; i < lights.n_directional_lights; i++) {
            let d = lights.directional_lights[i];
            glint += d.color.rgb * exp(-tau * slant(d.direction_to_light.y)) * glints(x, z, footprint, nrm, pbr_input.V, d.direction_to_light);
        }
    }
    out.color = vec4<f32>(out.color.rgb + glint * vis.x * view.exposure, out.color.a);
    // Seen through the saltation layer: the bed dimmed by e^{−τ/μ}, the grains' light filling
    // in (overlays show the bed alone).
    if (tau > 0.0 && terrain.overlay == 0u) {
        let seen = exp(-tau * slant(pbr_input.V.y));
        // The grains sit in the layer: the sun reaches them through half of it on average.
        let grains = terrain.sand_albedo.rgb * grain_light(pbr_input.V, terrain.sand_albedo.rgb, 0.5 * tau, terrain.sky_illuminance.rgb) * view.exposure;
        out.color = vec4<f32>(out.color.rgb * seen + grains * (1.0 - seen), out.color.a);
    }
    out.color = main_pass_post_lighting_processing(pbr_input, out.color);
    return out;
}
#endif
