// GPU passes of the sand simulation. Each entry point is the twin of a function in
// crates/aeolian_model/src/passes.rs (same order of operations, same f32 maths, same
// counter-based random numbers) and is dispatched by crates/bevy_aeolian/src/gpu.rs.
//
// Per step: entrain -> advance -> deposit, then every collapse interval
// (collapse_gate -> collapse_flux -> collapse_apply) x iterations, then end_step.
// Heights are integer quanta updated with integer atomics, so sums are order-independent.

struct KernelParams {
    width: u32, height: u32, cell_count: u32, capacity: u32,
    group_count: u32, seed: u32, integrator: u32, drag_law: u32,
    cell_size: f32, inv_cell_size: f32, domain_x: f32, domain_y: f32,
    quantum_m: f32, dt: f32, gravity: f32, u_star_over_kappa: f32,
    z0: f32, wind_dir_x: f32, wind_dir_y: f32, drag_k: f32,
    re_per_speed: f32, inv_response_time: f32, launch_prob: f32, launch_speed: f32,
    angle_min: f32, angle_span: f32, lateral_spread: f32, normal_restitution: f32,
    tangential_restitution: f32, rest_speed: f32, max_launches_per_cell: u32, allowed_axis_q: i32,
    allowed_diag_q: i32, skip_log: f32, rebound_max: f32, rebound_rate: f32,
    drag_k_over_re: f32, use_drag_table: u32, vegetation: u32, plant_count: u32,
    reference_height: f32, launch_speed_factor: f32,
    splash_model: u32, ejecta_per_speed: f32, ejecta_speed_mean: f32, ejecta_speed_max: f32,
    ejecta_angle_min: f32, ejecta_angle_span: f32, ejecta_lateral_spread: f32, feedback: u32,
    u_star: f32, air_density: f32, fluid_threshold: f32, feedback_tau_scale: f32,
    feedback_alpha: f32, ln_z0: f32,
    roll_length: f32, inv_tan_repose: f32, slope_width_cells: f32, ejecta_energy: f32, rebound_lateral_spread: f32,
    quanta_per_grain: u32, open_edges: u32, inflow_per_step: f32,
    fb_tiles_x: u32, fb_tiles_y: u32, fb_scale_x: f32, fb_scale_y: f32,
    max_cell_factor: f32,
    // Initial wind ratios; the live ones are per feedback tile in the stats buffer (FBW_RATIO).
    wind_ratio: array<f32, 32>,
}

// A plant (vegetation::GpuPlant). kind 0 = trunk, 1 = porous.
struct Plant { x: f32, y: f32, radius: f32, height: f32, trap_per_m: f32, kind: u32, _p0: u32, _p1: u32 }

struct Particle { pos: vec3<f32>, flags: u32, vel: vec3<f32>, key: u32 }

const FREE: u32 = 0u;
const AIRBORNE: u32 = 1u;
const RESTING: u32 = 2u;
// passes::ENTERING: came in across an open edge this step, its height still above the bed.
const ENTERING: u32 = 3u;
// Within a step only (GPU): reached the bed in advance, its landing still to run (impact).
const LANDED: u32 = 4u;
// passes::ENTERING_COPY: came in as a copy of a grain in flight, still at that grain's position.
const ENTERING_COPY: u32 = 5u;
// passes::INFLOW_DRAWS
const INFLOW_DRAWS: u32 = 64u;
const TAG_SKIP: u32 = 0x40000000u;
const TAG_BIRTH: u32 = 0x80000000u;
const TAG_INFLOW: u32 = 0x20000000u;

// Counter indices (64-bit, lo/hi words) — same order as `Counters` in passes.rs.
const C_LAUNCHES: u32 = 0u;
const C_IMPACTS: u32 = 1u;
const C_REBOUNDS: u32 = 2u;
const C_SPLASHES: u32 = 3u;
const C_DEPOSITS: u32 = 4u;
const C_THROTTLED: u32 = 5u;
const C_PARTICLE_STEPS: u32 = 6u;
const C_NONFINITE: u32 = 7u;
const C_FLUX_POS: u32 = 8u;
const C_FLUX_NEG: u32 = 9u;
const C_COLLAPSE_MOVED: u32 = 10u;
const C_COLLAPSE_ITERS: u32 = 11u;
const C_PLANT_COLLISIONS: u32 = 12u;
const C_PLANT_TRAPS: u32 = 13u;
const C_EJECTA_REQUESTED: u32 = 14u;
const C_EJECTIONS: u32 = 15u;
const C_EJECTA_DROPPED: u32 = 16u;
const C_INFLOW: u32 = 17u;
const C_OUTFLOW: u32 = 18u;
const N_COUNTERS: u32 = 19u;
// The 64-bit index (add64) of counter i: the first 17 lead the buffer, the open-edge pair
// sits after the sculpt words (passes::GPU_COUNTER_INDEX).
fn counter_index(i: u32) -> u32 { return select(i, i + 69u, i >= 17u); }
// State words after the counters (gpu.rs has the same layout).
const S_STEP: u32 = 34u;
const S_DIRTY: u32 = 35u;
// Wind feedback: aerodynamic launch gate (some tile open), mean bed fluid shear velocity
// (f32 bits). Words 40..168 held the one-tile feedback before it was tiled; unused.
const S_GATE: u32 = 36u;
const S_BED_SHEAR: u32 = 37u;
// Some cell can launch aerodynamically under the baked plants (launch-rate ratio > 0;
// vegetation::WindField::can_launch): set by tile_wind_factors, cleared by the CPU before it.
const S_LAUNCHABLE: u32 = 38u;
// The tiled feedback (feedback::FeedbackState; gpu.rs has the same layout), room for
// FB_MAX_TILES tiles: per tile and bin the drag sums (i64 lo/hi), smoothed stresses and wind
// ratios (f32 bits), then per tile the bed fluid shear velocity (f32 bits).
const FB_MAX_TILES: u32 = 256u;
const S_FB: u32 = 176u;
const FBW_DRAG: u32 = 176u;
const FBW_TAU: u32 = 16560u;   // S_FB + 64 × FB_MAX_TILES
const FBW_RATIO: u32 = 24752u; // S_FB + 96 × FB_MAX_TILES
const FBW_SHEAR: u32 = 32944u; // S_FB + 128 × FB_MAX_TILES
const FBW_FACTOR: u32 = 33200u; // S_FB + 129 × FB_MAX_TILES: per tile, the mean baked wind factor
// Sand added / removed by sculpting: 64-bit counters (add64 index → words 168..172).
const C_SCULPT_ADDED: u32 = 84u;
const C_SCULPT_REMOVED: u32 = 85u;
// Edits (aeolian_model::edit): per move of the frame, the quanta its sources gave (words
// 40..72) and its total destination weight (72..104, written by the CPU); the 64-bit total
// moved since the field started (counter 52 = words 104, 105).
const S_EDIT_GIVEN: u32 = 40u;
const S_EDIT_WEIGHT: u32 = 72u;
const C_EDIT_MOVED: u32 = 52u;
const MAX_COLUMN_QUANTA: i32 = 1073741824;
const FB_BINS: u32 = 32u;
const FB_Z_MIN: f32 = 2.0e-4;
const FB_RATIO: f32 = 1.3;
const KARMAN: f32 = 0.4;
const CELL_TRUNK: u32 = 1u;

const COLLAPSE_W_AXIS: i32 = 10000;
const COLLAPSE_W_DIAG: i32 = 7071;
const COLLAPSE_DEN: i32 = 136568;
const WG: u32 = 64u;

@group(0) @binding(0) var<storage, read> k: KernelParams;
@group(0) @binding(1) var<storage, read> bedrock: array<i32>;
@group(0) @binding(2) var<storage, read_write> sand: array<atomic<i32>>;
@group(0) @binding(3) var<storage, read_write> particles: array<Particle>;
@group(0) @binding(4) var<storage, read_write> stats: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> delta: array<i32>;
// What the renderer reads (render::SandFieldTexture): per cell (surface m, sand depth m,
// wind-speed factor, recent surface change m).
@group(0) @binding(6) var field_tex: texture_storage_2d<rgba32float, write>;
// f(Re) = C_D(Re)·Re at Re = i·DRAG_TABLE_DRE (kernel::drag_table()).
@group(0) @binding(7) var<storage, read> drag_table: array<f32>;

// The baked wind field (vegetation::WindField), read only when VEGETATION == 1:
// per cell (wind factor, z0, launch-rate ratio, flags as bits), cell → plant, plants.
@group(0) @binding(8) var<storage, read> wind_cells: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read> plant_of_cell: array<i32>;
@group(0) @binding(10) var<storage, read> plants: array<Plant>;
// Ejecta asked for by impacts, per cell (literature splash); launched and cleared by entrain.
// Ejecta asked for per cell, then their impact points' x and y sums (3 × cell_count words),
// then the pending-cell masks (ejecta_mask_word): per entrainment group one bit per owned
// cell, set by the impact that first asks for ejecta there, so entrain visits only those
// cells instead of walking every cell of its group each step.
@group(0) @binding(11) var<storage, read_write> ejecta: array<atomic<u32>>;
// write_heights only: x = relaxation weight of the reference surface for this write
// (1 − exp(−elapsed / τ)), and the reference surface itself (m).
@group(0) @binding(12) var<storage, read> render_params: vec4<f32>;
@group(0) @binding(13) var<storage, read_write> surface_ref: array<f32>;
// The frame's bed edits (render_params y, z, w: entry counts as u32 bits): [0, y) sculpt
// (cell, requested change in quanta); [y, y + z) edit sources (cell, quanta wanted, move);
// [y + z, y + z + w) edit destinations (cell, weight, weight of the move's earlier entries, move).
@group(0) @binding(14) var<storage, read> sculpt_list: array<vec4<i32>>;
// Active lists (see advance): two lists of slots in flight, one of resting slots and one of
// landed slots (impact), 4 × capacity.
@group(0) @binding(15) var<storage, read_write> lists: array<u32>;
// Lengths of the lists (flight 0 and 1, resting, landed), which of the two flight lists is
// this step's (LIST_CUR), whether advance ran this step (LIST_ADVANCED; a step without
// it keeps its list as it is), and the grains in flight at the step's start (LIST_IN_FLIGHT).
@group(0) @binding(16) var<storage, read_write> list_counts: array<atomic<u32>, 7>;
const LIST_REST: u32 = 2u;
const LIST_CUR: u32 = 3u;
const LIST_ADVANCED: u32 = 4u;
const LIST_IMPACT: u32 = 5u;
// The grains in flight at the start of the step (end_one_step): passes::inflow_window's n.
const LIST_IN_FLIGHT: u32 = 6u;
// Per tile of BED_TILE × BED_TILE cells (row-major, width / BED_TILE tiles a row), an upper
// bound on its cells' surface in quanta: exact when `bed_tiles_rebuild` ran (at creation, by
// the engine's CPU copy, and at every collapse step), raised by `raise_bed_tile` wherever a
// pass raises a cell, never lowered between (a launch or a take leaves it a bound). It lets
// `landing_fraction` skip the march for a step that passes above every cell it could sample.
// Only when width and height are multiples of BED_TILE (`bed_tiles_on`).
@group(0) @binding(17) var<storage, read_write> bed_tile_max: array<atomic<u32>>;

// The kernel's mode switches as pipeline constants (gpu::Modes sets them from the kernel
// constants of the same meaning): the branches of unused modes fold away when a pipeline is
// built, instead of running masked on every lane.
override INTEGRATOR: u32 = 1u;
override DRAG_LAW: u32 = 0u;
override DRAG_TABLE: u32 = 1u;
override SPLASH_MODEL: u32 = 1u;
override VEGETATION: u32 = 0u;
override FEEDBACK: u32 = 1u;
override OPEN_EDGES: u32 = 0u;
// 1 when the wind feedback has more than one tile.
override FB_TILED: u32 = 0u;
// 0 only to test that the march's shortcut (path_above_bed) changes nothing.
override MARCH_SHORTCUT: u32 = 1u;
// 1 when the aerodynamic launch expectation per cell and step is 1 or more (a whole launch
// per cell every step: hard inputs); below it entrain's loop over every cell folds away.
override LAUNCH_FULL: u32 = 1u;

const DRAG_TABLE_LEN: u32 = 4096u;
const DRAG_TABLE_DRE: f32 = 0.25;

var<workgroup> wg_count: array<atomic<u32>, 19>;
var<workgroup> wg_drag: array<atomic<i32>, 32>;

// ---------- shared helpers (twins of rng.rs / kernel.rs / passes.rs) ----------

fn lowbias32(x0: u32) -> u32 {
    var x = x0;
    x ^= x >> 16u;
    x *= 0x7feb352du;
    x ^= x >> 15u;
    x *= 0x846ca68bu;
    x ^= x >> 16u;
    return x;
}

fn hash4(a: u32, b: u32, c: u32, d: u32) -> u32 {
    return lowbias32(lowbias32(lowbias32(lowbias32(a) ^ b) ^ c) ^ d);
}

fn unit_open0(h: u32) -> f32 {
    return f32((h >> 8u) + 1u) * (1.0 / 16777216.0);
}

fn grain_draw(key: u32, step: u32, r: u32) -> f32 {
    return unit_open0(hash4(key, step, r, 0x68e31da4u));
}

fn add64(i: u32, x: u32) {
    if (x == 0u) { return; }
    let old = atomicAdd(&stats[2u * i], x);
    if (old > 0xffffffffu - x) {
        atomicAdd(&stats[2u * i + 1u], 1u);
    }
}

// Adds a signed 32-bit value to a 64-bit two's-complement lo/hi word pair.
fn add_signed64(w: u32, x: i32) {
    if (x == 0) { return; }
    let ux = bitcast<u32>(x);
    let old = atomicAdd(&stats[w], ux);
    var hi = 0u;
    if (old > 0xffffffffu - ux) { hi = 1u; }
    if (x < 0) { hi += 0xffffffffu; }
    if (hi != 0u) { atomicAdd(&stats[w + 1u], hi); }
}

// Linear thread index of a 1-D dispatch that may have been folded into 2-D.
fn thread_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

// Bed surface, quanta and metres. (A plain, non-atomic view of the bed for the passes that
// only read it was measured on lavapipe: no difference, so every pass reads through atomics.)
fn surface_q(i: u32) -> i32 {
    return bedrock[i] + atomicLoad(&sand[i]);
}

fn surface_m(i: u32) -> f32 {
    return f32(surface_q(i)) * k.quantum_m;
}

// The bed tiles (GPU only, like the active lists; ARCHITECTURE.md, "The march's shortcut"):
// 8 × 8 cells; they need whole tiles, so that a periodic wrap of cells is a wrap of tiles.
const BED_TILE_SHIFT: u32 = 3u;
fn bed_tiles_on() -> bool {
    return (k.width & ((1u << BED_TILE_SHIFT) - 1u)) == 0u && (k.height & ((1u << BED_TILE_SHIFT) - 1u)) == 0u;
}

// After a pass raised cell i: its tile's bound covers the new surface.
fn raise_bed_tile(i: u32) {
    if (!bed_tiles_on()) { return; }
    let x = i % k.width;
    let y = i / k.width;
    let t = (y >> BED_TILE_SHIFT) * (k.width >> BED_TILE_SHIFT) + (x >> BED_TILE_SHIFT);
    atomicMax(&bed_tile_max[t], u32(max(surface_q(i), 0)));
}

// True if the straight step p0 → p1 stays above every cell the
// march would sample (the bilinear surface at p0, at each sample and at p1 is a convex
// combination of the cells in the step's box, one cell wider each side), with a margin for
// f32 rounding; then the march would return −1 (no landing), so skipping it changes nothing.
// False where the box spans more than 3 × 3 tiles or a side has one tile (the march runs).
fn path_above_bed(p0: vec3<f32>, p1: vec3<f32>) -> bool {
    if (MARCH_SHORTCUT == 0u || !bed_tiles_on()) { return false; }
    let cx0 = i32(floor(min(p0.x, p1.x) * k.inv_cell_size - 0.5));
    let cx1 = i32(floor(max(p0.x, p1.x) * k.inv_cell_size - 0.5)) + 1;
    let cy0 = i32(floor(min(p0.y, p1.y) * k.inv_cell_size - 0.5));
    let cy1 = i32(floor(max(p0.y, p1.y) * k.inv_cell_size - 0.5)) + 1;
    let tx0 = cx0 >> BED_TILE_SHIFT;
    let tx1 = cx1 >> BED_TILE_SHIFT;
    let ty0 = cy0 >> BED_TILE_SHIFT;
    let ty1 = cy1 >> BED_TILE_SHIFT;
    let ntx = i32(k.width >> BED_TILE_SHIFT);
    let nty = i32(k.height >> BED_TILE_SHIFT);
    // edge_index wraps [-n, 2n): the box's tiles lie in [-1, n], so n ≥ 2.
    if (tx1 - tx0 > 2 || ty1 - ty0 > 2 || ntx < 2 || nty < 2) { return false; }
    var top = 0u;
    for (var ty = ty0; ty <= ty1; ty++) {
        let row = edge_index(ty, nty) * ntx;
        for (var tx = tx0; tx <= tx1; tx++) {
            top = max(top, atomicLoad(&bed_tile_max[u32(row + edge_index(tx, ntx))]));
        }
    }
    let zt = f32(top) * k.quantum_m;
    return min(p0.z, p1.z) - zt > PATH_ABOVE_MARGIN * (abs(zt) + abs(p0.z) + abs(p1.z)) + 1.0e-9;
}

// Column and row of the cell under p (clamped into the grid).
fn cell_xy(p: vec3<f32>) -> vec2<i32> {
    let cx = i32(clamp(floor(p.x * k.inv_cell_size), 0.0, f32(k.width - 1u)));
    let cy = i32(clamp(floor(p.y * k.inv_cell_size), 0.0, f32(k.height - 1u)));
    return vec2<i32>(cx, cy);
}

fn cell_of(p: vec3<f32>) -> u32 {
    let c = cell_xy(p);
    return u32(c.y) * k.width + u32(c.x);
}

fn wrap(x: f32, len: f32) -> f32 {
    let w = x - floor(x / len) * len;
    if (w >= len || w < 0.0) { return 0.0; }
    return w;
}

// passes::fold / offset / outside / edge_index: periodic or open edges.
fn fold(x: f32, len: f32) -> f32 {
    if (OPEN_EDGES == 1u) { return x; }
    return wrap(x, len);
}

fn outside(p: vec3<f32>) -> bool {
    return !(p.x >= 0.0 && p.x < k.domain_x && p.y >= 0.0 && p.y < k.domain_y);
}

fn edge_index(i: i32, n: i32) -> i32 {
    if (OPEN_EDGES == 1u) { return clamp(i, 0, n - 1); }
    return wrap_index(i, n);
}

// kernel::FeedbackAt: the four feedback tiles around a point and their bilinear weights.
struct FbAt { tile: vec4<u32>, w: vec4<f32> }

fn fb_single() -> FbAt { return FbAt(vec4<u32>(0u), vec4<f32>(1.0, 0.0, 0.0, 0.0)); }

// kernel::feedback_at
fn feedback_at(x: f32, y: f32) -> FbAt {
    if (FB_TILED == 0u) { return fb_single(); }
    let nx = i32(k.fb_tiles_x);
    let ny = i32(k.fb_tiles_y);
    let fx = x * k.fb_scale_x - 0.5;
    let fy = y * k.fb_scale_y - 0.5;
    let ix = floor(fx);
    let iy = floor(fy);
    let tx = fx - ix;
    let ty = fy - iy;
    let x0 = u32(edge_index(i32(ix), nx));
    let x1 = u32(edge_index(i32(ix) + 1, nx));
    let y0 = u32(edge_index(i32(iy), ny)) * k.fb_tiles_x;
    let y1 = u32(edge_index(i32(iy) + 1, ny)) * k.fb_tiles_x;
    return FbAt(vec4<u32>(y0 + x0, y0 + x1, y1 + x0, y1 + x1),
                vec4<f32>((1.0 - tx) * (1.0 - ty), tx * (1.0 - ty), (1.0 - tx) * ty, tx * ty));
}

// kernel::feedback_tile
fn feedback_tile(x: f32, y: f32) -> u32 {
    return feedback_tile_axis(y, k.fb_scale_y, k.fb_tiles_y) * k.fb_tiles_x + feedback_tile_axis(x, k.fb_scale_x, k.fb_tiles_x);
}

// kernel::feedback_tile along one axis: the tile of coordinate x (m), floored and clamped.
fn feedback_tile_axis(x: f32, scale: f32, tiles: u32) -> u32 {
    return u32(clamp(floor(x * scale), 0.0, f32(tiles - 1u)));
}

// kernel::WindEnv
struct WindEnv { z_bed: f32, factor: f32, z0: f32, ln_z0: f32, fb: FbAt }

fn env_of(i: u32) -> WindEnv {
    if (VEGETATION == 1u) {
        let c = wind_cells[i];
        return WindEnv(surface_m(i), c.x, c.y, log(c.y), fb_single());
    }
    return WindEnv(surface_m(i), 1.0, k.z0, k.ln_z0, fb_single());
}

fn min_image(d: f32, len: f32) -> f32 {
    return d - floor(d / len + 0.5) * len;
}

fn offset(d: f32, len: f32) -> f32 {
    if (OPEN_EDGES == 1u) { return d; }
    return min_image(d, len);
}

fn is_trunk(i: u32) -> bool {
    return VEGETATION == 1u && (bitcast<u32>(wind_cells[i].w) & CELL_TRUNK) != 0u;
}

// kernel::feedback_bin / wind_ratio_at
fn feedback_bin(z: f32) -> u32 {
    if (z <= FB_Z_MIN) { return 0u; }
    let t = log(z / FB_Z_MIN) * (1.0 / log(FB_RATIO));
    return min(u32(floor(t)), FB_BINS - 1u);
}

fn ratio_word(i: u32) -> f32 {
    return bitcast<f32>(atomicLoad(&stats[FBW_RATIO + i]));
}

// The ratio of tile `tile` at bin i, linear by f towards bin i + 1.
fn tile_ratio(tile: u32, i: u32, f: f32) -> f32 {
    let b = tile * FB_BINS + i;
    let a = ratio_word(b);
    if (f == 0.0) { return a; }
    return a + f * (ratio_word(b + 1u) - a);
}

// kernel::wind_ratio_at_ln: linear in ln z between bin edges, bilinear between tiles.
fn wind_ratio_at_ln(fb: FbAt, ln_z: f32) -> f32 {
    let t = (ln_z - log(FB_Z_MIN)) * (1.0 / log(FB_RATIO));
    var i = 0u;
    var f = 0.0;
    if (t > 0.0) {
        let j = floor(t);
        if (j >= f32(FB_BINS - 1u)) { i = FB_BINS - 1u; } else { i = u32(j); f = t - j; }
    }
    if (FB_TILED == 0u) { return tile_ratio(0u, i, f); }
    return tile_ratio(fb.tile.x, i, f) * fb.w.x + tile_ratio(fb.tile.y, i, f) * fb.w.y
         + tile_ratio(fb.tile.z, i, f) * fb.w.z + tile_ratio(fb.tile.w, i, f) * fb.w.w;
}

// feedback::FeedbackState::tile_launch_share: the excess bed stress over the tile's grain-free air's.
fn tile_launch_share(t: u32) -> f32 {
    let ub = bitcast<f32>(atomicLoad(&stats[FBW_SHEAR + t]));
    let ut = k.fluid_threshold;
    if (!(ub > ut)) { return 0.0; }
    let us = bitcast<f32>(atomicLoad(&stats[FBW_FACTOR + t])) * k.u_star;
    return min((ub * ub - ut * ut) / (us * us - ut * ut), 1.0);
}

// feedback::FeedbackState::tile_fed_fraction: g² = u_b²/(f u*)², at most 1.
fn tile_fed_fraction(t: u32) -> f32 {
    let us = bitcast<f32>(atomicLoad(&stats[FBW_FACTOR + t])) * k.u_star;
    if (!(us > 0.0)) { return 0.0; }
    let ub = bitcast<f32>(atomicLoad(&stats[FBW_SHEAR + t]));
    return min((ub * ub) / (us * us), 1.0);
}

// feedback::FeedbackState::cell_launch_share: the cell's own excess bed stress under its
// wind factor f_c, the grain-borne part of the stress the tiles'.
fn cell_launch_share(fa: FbAt, f_c: f32) -> f32 {
    var g2 = 0.0;
    if (FB_TILED == 0u) {
        g2 = tile_fed_fraction(0u);
    } else {
        g2 = tile_fed_fraction(fa.tile.x) * fa.w.x + tile_fed_fraction(fa.tile.y) * fa.w.y
           + tile_fed_fraction(fa.tile.z) * fa.w.z + tile_fed_fraction(fa.tile.w) * fa.w.w;
    }
    let u = f_c * k.u_star;
    let ut = k.fluid_threshold;
    let ub2 = g2 * u * u;
    if (!(ub2 > ut * ut)) { return 0.0; }
    return min((ub2 - ut * ut) / (u * u - ut * ut), 1.0);
}

// passes::launch_share: the share of the undisturbed aerodynamic launch rate at a cell's centre.
fn launch_share(cell: u32) -> f32 {
    if (FEEDBACK != 1u) { return 1.0; }
    let cx = f32(cell % k.width);
    let cy = f32(cell / k.width);
    if (VEGETATION == 1u) {
        return cell_launch_share(feedback_at((cx + 0.5) * k.cell_size, (cy + 0.5) * k.cell_size), wind_cells[cell].x);
    }
    if (FB_TILED == 0u) { return tile_launch_share(0u); }
    let fa = feedback_at((cx + 0.5) * k.cell_size, (cy + 0.5) * k.cell_size);
    return tile_launch_share(fa.tile.x) * fa.w.x + tile_launch_share(fa.tile.y) * fa.w.y
         + tile_launch_share(fa.tile.z) * fa.w.z + tile_launch_share(fa.tile.w) * fa.w.w;
}

fn wind_speed(env: WindEnv, z: f32) -> f32 {
    if (z > env.z0) {
        let ln_z = log(z);
        let u = env.factor * k.u_star_over_kappa * (ln_z - env.ln_z0);
        if (FEEDBACK == 1u) { return u * wind_ratio_at_ln(env.fb, ln_z); }
        return u;
    }
    return 0.0;
}

fn wind_at(env: WindEnv, z: f32) -> vec3<f32> {
    let u = wind_speed(env, z);
    return vec3<f32>(u * k.wind_dir_x, u * k.wind_dir_y, 0.0);
}

fn cheng_cd(re0: f32) -> f32 {
    let re = max(re0, 1e-6);
    let a = exp(0.43 * log(1.0 + 0.27 * re));
    let b = exp(0.38 * log(re));
    return 24.0 / re * a + 0.47 * (1.0 - exp(-0.04 * b));
}

fn drag_rate(s: f32) -> f32 {
    if (DRAG_LAW == 1u) { return k.inv_response_time; }
    let re = s * k.re_per_speed;
    let x = re * (1.0 / DRAG_TABLE_DRE);
    if (DRAG_TABLE == 1u && x < f32(DRAG_TABLE_LEN - 1u)) {
        let i = floor(x);
        let j = u32(i);
        let f = drag_table[j] + (x - i) * (drag_table[j + 1u] - drag_table[j]);
        return k.drag_k_over_re * f;
    }
    return k.drag_k * cheng_cd(re) * s;
}

fn accel(v: vec3<f32>, u: vec3<f32>) -> vec3<f32> {
    let rel = u - v;
    var a = rel * drag_rate(length(rel));
    a.z -= k.gravity;
    return a;
}

struct State { p: vec3<f32>, v: vec3<f32> }

fn flight_step(p: vec3<f32>, v: vec3<f32>, env: WindEnv, dt: f32) -> State {
    let z_bed = env.z_bed;
    if (INTEGRATOR == 0u) {
        let a = accel(v, wind_at(env, p.z - z_bed));
        let v1 = v + a * dt;
        return State(p + v1 * dt, v1);
    }
    if (INTEGRATOR == 2u) {
        let a1 = accel(v, wind_at(env, p.z - z_bed));
        let p2 = p + v * (0.5 * dt);
        let v2 = v + a1 * (0.5 * dt);
        let a2 = accel(v2, wind_at(env, p2.z - z_bed));
        let p3 = p + v2 * (0.5 * dt);
        let v3 = v + a2 * (0.5 * dt);
        let a3 = accel(v3, wind_at(env, p3.z - z_bed));
        let p4 = p + v3 * dt;
        let v4 = v + a3 * dt;
        let a4 = accel(v4, wind_at(env, p4.z - z_bed));
        let dp = v + (v2 + v3) * 2.0 + v4;
        let dv = a1 + (a2 + a3) * 2.0 + a4;
        return State(p + dp * (dt / 6.0), v + dv * (dt / 6.0));
    }
    let z_mid = p.z - z_bed + 0.5 * v.z * dt;
    let u = wind_at(env, z_mid);
    let x = drag_rate(length(u - v)) * dt;
    var phi: f32;
    var psi: f32;
    if (x < 1e-2) {
        phi = 1.0 - x * (0.5 - x * (1.0 / 6.0 - x / 24.0));
        psi = 0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0));
    } else {
        let e = exp(-x);
        phi = (1.0 - e) / x;
        psi = (x - 1.0 + e) / (x * x);
    }
    let e = 1.0 - x * phi;
    let g = vec3<f32>(0.0, 0.0, -k.gravity);
    let v1 = v * e + u * (1.0 - e) + g * (dt * phi);
    let p1 = p + u * dt + (v - u) * (dt * phi) + g * (dt * dt * psi);
    return State(p1, v1);
}

// passes::surface_bilinear
fn surface_bilinear(x: f32, y: f32) -> f32 {
    return surface_grad(x, y).x;
}

// passes::surface_grad: (z, dz/dx, dz/dy) of the bilinear surface.
fn surface_grad(x: f32, y: f32) -> vec3<f32> {
    let fx = x * k.inv_cell_size - 0.5;
    let fy = y * k.inv_cell_size - 0.5;
    let ix = floor(fx);
    let iy = floor(fy);
    let tx = fx - ix;
    let ty = fy - iy;
    let w = i32(k.width);
    let h = i32(k.height);
    // Periodic neighbours without integer division (a CPU driver runs vector `%` lane by
    // lane): the grain is wrapped into the domain, so ix, iy lie in [-1, w - 1], [-1, h - 1].
    // Open edges clamp (zero gradient beyond the edge).
    let x0 = edge_index(i32(ix), w);
    let y0 = edge_index(i32(iy), h);
    let x1 = edge_index(i32(ix) + 1, w);
    let y1 = edge_index(i32(iy) + 1, h);
    let z00 = surface_m(u32(y0 * w + x0));
    let z10 = surface_m(u32(y0 * w + x1));
    let z01 = surface_m(u32(y1 * w + x0));
    let z11 = surface_m(u32(y1 * w + x1));
    let a = z00 + tx * (z10 - z00);
    let b = z01 + tx * (z11 - z01);
    let gx = ((z10 - z00) + ty * ((z11 - z01) - (z10 - z00))) * k.inv_cell_size;
    let gy = (b - a) * k.inv_cell_size;
    return vec3<f32>(a + ty * (b - a), gx, gy);
}

// passes::normal_of
fn normal_of(gx: f32, gy: f32) -> vec3<f32> {
    let v = vec3<f32>(-gx, -gy, 1.0);
    return v * (1.0 / length(v));
}

// passes::MARCH_SLOPE_BOUND, MARCH_MAX_SAMPLES
const MARCH_SLOPE_BOUND: f32 = 1.5;
const MARCH_MAX_SAMPLES: u32 = 64u;
// path_above_bed's margin, relative to the heights compared: the bilinear samples and the
// path's heights carry at most ~6 f32 roundings (7e-7 of the largest height); this is 4× that.
const PATH_ABOVE_MARGIN: f32 = 1.0e-6;

// passes::landing_fraction: fraction of the step p0 -> p1 at which the grain meets the bed,
// or -1 if it stays above.
fn landing_fraction(p0: vec3<f32>, p1: vec3<f32>, zb1: f32, zc0: f32) -> f32 {
    let dx = p1.x - p0.x;
    let dy = p1.y - p0.y;
    let l = sqrt(dx * dx + dy * dy);
    let cells = l * k.inv_cell_size;
    let h1 = p1.z - zb1;
    let clear = min(p0.z, p1.z) - max(zc0, zb1) > MARCH_SLOPE_BOUND * (0.5 * l + k.cell_size);
    if (!(cells > 1.0) || clear) {
        if (h1 > 0.0) { return -1.0; }
        let h0 = p0.z - zb1;
        if (h0 > 0.0) { return h0 / (h0 - h1); }
        return 1.0;
    }
    if (path_above_bed(p0, p1)) { return -1.0; }
    let n = min(u32(min(cells, f32(MARCH_MAX_SAMPLES))) + 1u, MARCH_MAX_SAMPLES);
    let inv_n = 1.0 / f32(n);
    var h_prev = p0.z - surface_bilinear(p0.x, p0.y);
    var t_prev = 0.0;
    for (var i = 1u; i <= n; i += 1u) {
        let t = f32(i) * inv_n;
        var h = h1;
        if (i != n) { h = p0.z + t * (p1.z - p0.z) - surface_bilinear(p0.x + t * dx, p0.y + t * dy); }
        if (h <= 0.0) {
            if (h_prev > 0.0) { return t_prev + (t - t_prev) * (h_prev / (h_prev - h)); }
            if (i == n) { return 1.0; }
        }
        h_prev = h;
        t_prev = t;
    }
    return -1.0;
}

// passes::IMPACT_POINT_UNITS, impact_point_units
const IMPACT_POINT_UNITS: f32 = 1024.0;
fn impact_point_units(x: f32) -> u32 {
    let f = x * k.inv_cell_size;
    return u32(clamp((f - floor(f)) * IMPACT_POINT_UNITS, 0.0, IMPACT_POINT_UNITS - 1.0));
}

// passes::SLOPE_WINDOW_MAX_CELLS
const SLOPE_WINDOW_MAX_CELLS: u32 = 12u;
// passes::SLOPE_MIN_SPREAD
const SLOPE_MIN_SPREAD: f32 = 1.0e-3;

// passes::bed_slope
fn bed_slope(x: f32, y: f32, gx: f32, gy: f32) -> vec2<f32> {
    if (k.slope_width_cells >= 1.0) { return smoothed_slope(x, y); }
    return vec2<f32>(gx, gy);
}

// Any i into [0, n) (the slope window reaches further than wrap_index's [-n, 2n)).
fn wrap_far(i: i32, n: i32) -> i32 {
    return ((i % n) + n) % n;
}

// passes::smoothed_slope: the gradient of the Gaussian-weighted plane fit around (x, y).
fn smoothed_slope(x: f32, y: f32) -> vec2<f32> {
    let s = k.slope_width_cells;
    let r = min(u32(2.0 * s) + 1u, SLOPE_WINDOW_MAX_CELLS);
    let inv_2s2 = 0.5 / (s * s);
    let fx = x * k.inv_cell_size - 0.5;
    let fy = y * k.inv_cell_size - 0.5;
    let cx = floor(fx);
    let cy = floor(fy);
    let tx = fx - cx;
    let ty = fy - cy;
    let w = i32(k.width);
    let h = i32(k.height);
    let ix0 = i32(cx) + 1 - i32(r);
    let iy0 = i32(cy) + 1 - i32(r);
    // 2 × SLOPE_WINDOW_MAX_CELLS weights per axis (the Rust twin sizes its arrays the same).
    var wx: array<f32, 24>;
    var wy: array<f32, 24>;
    for (var i = 0u; i < 2u * r; i++) {
        let o = f32(i) - f32(r - 1u);
        wx[i] = exp(-(o - tx) * (o - tx) * inv_2s2);
        wy[i] = exp(-(o - ty) * (o - ty) * inv_2s2);
    }
    let base = surface_q(u32(edge_index(i32(cy), h) * w + edge_index(i32(cx), w)));
    var sw = 0.0; var sx = 0.0; var sy = 0.0; var sxx = 0.0; var sxy = 0.0; var syy = 0.0;
    var sh = 0.0; var sxh = 0.0; var syh = 0.0;
    for (var j = 0u; j < 2u * r; j++) {
        let iy = iy0 + i32(j);
        if (OPEN_EDGES == 1u && (iy < 0 || iy >= h)) { continue; }
        let row = u32(wrap_far(iy, h) * w);
        let dy = f32(j) - f32(r - 1u) - ty;
        for (var i = 0u; i < 2u * r; i++) {
            let ix = ix0 + i32(i);
            if (OPEN_EDGES == 1u && (ix < 0 || ix >= w)) { continue; }
            let dx = f32(i) - f32(r - 1u) - tx;
            let wt = wy[j] * wx[i];
            let z = f32(surface_q(row + u32(wrap_far(ix, w))) - base);
            sw += wt;
            sx += wt * dx;
            sy += wt * dy;
            sxx += wt * dx * dx;
            sxy += wt * dx * dy;
            syy += wt * dy * dy;
            sh += wt * z;
            sxh += wt * dx * z;
            syh += wt * dy * z;
        }
    }
    let mx = sx / sw;
    let my = sy / sw;
    let mh = sh / sw;
    let cxx = sxx - sx * mx;
    let cxy = sxy - sx * my;
    let cyy = syy - sy * my;
    let cxh = sxh - sx * mh;
    let cyh = syh - sy * mh;
    let det = cxx * cyy - cxy * cxy;
    let unit = k.quantum_m * k.inv_cell_size;
    let eps = SLOPE_MIN_SPREAD * sw;
    if (!(cxx > eps && cyy > eps && det > eps * eps)) {
        return vec2<f32>(select(0.0, cxh / cxx * unit, cxx > eps), select(0.0, cyh / cyy * unit, cyy > eps));
    }
    let scale = unit / det;
    return vec2<f32>((cyy * cxh - cxy * cyh) * scale, (cxx * cyh - cxy * cxh) * scale);
}

// passes::roll_downslope
fn roll_downslope(p: vec3<f32>, gx: f32, gy: f32) -> vec3<f32> {
    let s2 = gx * gx + gy * gy;
    if (k.roll_length > 0.0 && s2 > 0.0) {
        let s = sqrt(s2);
        let r = k.roll_length * min(s * k.inv_tan_repose, 1.0) / s;
        return vec3<f32>(fold(p.x - gx * r, k.domain_x), fold(p.y - gy * r, k.domain_y), p.z);
    }
    return p;
}

// passes::REBOUND_E and REBOUND_EZ (the sand-on-sand fit).
const REBOUND_E0: f32 = 0.76;
const REBOUND_E1: f32 = 0.78;
const REBOUND_EZ0: f32 = 0.40;
const REBOUND_EZ1: f32 = 0.39;

// passes::rebound_restitution: e(θ) = v_out/v_in.
fn rebound_restitution(sin_t: f32) -> f32 {
    return clamp(REBOUND_E0 - REBOUND_E1 * sin_t, 0.0, 1.0);
}

// passes::impact_energy_loss: 1 − e(θ)².
fn impact_energy_loss(sin_t: f32) -> f32 {
    let e = rebound_restitution(sin_t);
    return 1.0 - e * e;
}

// kernel::cross, spelled out in the CPU twin's order.
fn cross_cpu(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

// Index i wrapped into [0, n) for i in [-n, 2n) (every caller's range), division-free.
fn wrap_index(i: i32, n: i32) -> i32 {
    return select(select(i, i - n, i >= n), i + n, i < 0);
}

fn launch_velocity(speed: f32, r_angle: f32, r_azimuth: f32) -> vec3<f32> {
    let alpha = k.angle_min + r_angle * k.angle_span;
    let delta_az = (2.0 * r_azimuth - 1.0) * k.lateral_spread;
    return directed_velocity(speed, alpha, delta_az);
}

// passes::directed_velocity
fn directed_velocity(speed: f32, alpha: f32, delta_az: f32) -> vec3<f32> {
    let sd = sin(delta_az);
    let cd = cos(delta_az);
    let hx = k.wind_dir_x * cd - k.wind_dir_y * sd;
    let hy = k.wind_dir_x * sd + k.wind_dir_y * cd;
    let sa = sin(alpha);
    let ca = cos(alpha);
    return vec3<f32>(speed * ca * hx, speed * ca * hy, speed * sa);
}

// ---------- entrain: one thread per group (owns cells g, g+G, ... and slots g, g+G, ...) ----

var<private> g_slot: u32;
var<private> g_attempts: u32;

// The pending-cell masks: group g owns cells g + i·G (i < ⌈cells / G⌉), one bit per i, in
// ⌈⌈cells / G⌉ / 32⌉ words after the three per-cell arrays. Visiting the set bits in
// ascending order is the order of the CPU twin's walk over the group's cells, so launches
// are the same (a cell whose bit is set but asks for nothing is skipped as before).
fn ejecta_mask_words() -> u32 {
    let per_group = (k.cell_count + k.group_count - 1u) / k.group_count;
    return (per_group + 31u) / 32u;
}

fn mark_ejecta_cell(cell: u32) {
    let g = cell % k.group_count;
    let i = cell / k.group_count;
    atomicOr(&ejecta[3u * k.cell_count + g * ejecta_mask_words() + (i >> 5u)], 1u << (i & 31u));
}

// passes::ejecta_velocity
fn ejecta_velocity(r_speed: f32, r_angle: f32, r_azimuth: f32) -> vec3<f32> {
    let speed = min(-k.ejecta_speed_mean * log(r_speed), k.ejecta_speed_max);
    let alpha = k.ejecta_angle_min + r_angle * k.ejecta_angle_span;
    let delta_az = (2.0 * r_azimuth - 1.0) * k.ejecta_lateral_spread;
    return directed_velocity(speed, alpha, delta_az);
}

// passes::launch_speed_in: the plant-free rule's launch speed (the undisturbed wind at the
// reference height) in air of wind factor `factor` over roughness `z0`.
fn launch_speed_in(factor: f32, z0: f32) -> f32 {
    if (k.reference_height > z0) {
        return k.launch_speed_factor * factor * k.u_star_over_kappa * (log(k.reference_height) - log(z0));
    }
    return 0.0;
}

// passes::Launch
const LAUNCH_DONE: u32 = 0u;
const LAUNCH_NO_SLOT: u32 = 1u;
const LAUNCH_NONE: u32 = 2u;

// passes::launch_one: the caller counts launches and throttling.
// An ejectum leaves from its impact point `at` (1/1024 cell), an aerodynamic launch from a
// random point of the cell.
fn launch_one(step: u32, g: u32, cell: u32, nslots: u32, ejectum: bool, at: vec2<u32>, share: f32) -> u32 {
    let attempt = g_attempts;
    g_attempts += 1u;
    let m = i32(k.quanta_per_grain);
    if (atomicLoad(&sand[cell]) < m) { return LAUNCH_NONE; }
    let key = hash4(k.seed, step, g, TAG_BIRTH | attempt);
    var speed = k.launch_speed;
    if (VEGETATION == 0u && share < 1.0 && unit_open0(hash4(key, 4u, 0u, 0u)) > share) { return LAUNCH_NONE; }
    if (VEGETATION == 1u && !ejectum) {
        let c = wind_cells[cell];
        if (unit_open0(hash4(key, 4u, 0u, 0u)) > c.z * share) { return LAUNCH_NONE; }
        speed = launch_speed_in(c.x, c.y);
        if (!(speed >= k.rest_speed)) { return LAUNCH_NONE; }
    }
    loop {
        if (g_slot >= nslots) { break; }
        if (particles[g + g_slot * k.group_count].flags == FREE) { break; }
        g_slot += 1u;
    }
    if (g_slot >= nslots) {
        return LAUNCH_NO_SLOT;
    }
    let s = g + g_slot * k.group_count;
    g_slot += 1u;
    atomicSub(&sand[cell], m);
    let cx = f32(cell % k.width);
    let cy = f32(cell / k.width);
    var x: f32;
    var y: f32;
    if (ejectum) {
        x = (cx + (f32(at.x) + 0.5) * (1.0 / IMPACT_POINT_UNITS)) * k.cell_size;
        y = (cy + (f32(at.y) + 0.5) * (1.0 / IMPACT_POINT_UNITS)) * k.cell_size;
    } else {
        x = (cx + 0.5 + (unit_open0(hash4(key, 0u, 0u, 0u)) - 0.5) * 0.998) * k.cell_size;
        y = (cy + 0.5 + (unit_open0(hash4(key, 1u, 0u, 0u)) - 0.5) * 0.998) * k.cell_size;
    }
    let z = surface_m(cell);
    let r2 = unit_open0(hash4(key, 2u, 0u, 0u));
    let r3 = unit_open0(hash4(key, 3u, 0u, 0u));
    var v: vec3<f32>;
    if (ejectum) {
        v = ejecta_velocity(unit_open0(hash4(key, 5u, 0u, 0u)), r2, r3);
    } else {
        v = launch_velocity(speed, r2, r3);
    }
    particles[s] = Particle(vec3<f32>(x, y, z), AIRBORNE, v, key);
    append_active(s);
    return LAUNCH_DONE;
}

// passes::inflow_count: incoming grains this step (open edges), stochastic rounding. An
// inflow needs open edges (SandParams::validate), so a periodic field's pipelines compile
// the inflow out: lavapipe runs code it does not take once per vector (docs/benchmarks.md).
fn inflow_count(step: u32) -> u32 {
    if (OPEN_EDGES == 0u || !(k.inflow_per_step > 0.0)) { return 0u; }
    let n = floor(k.inflow_per_step);
    let u = unit_open0(hash4(k.seed, step, 0x1AF10E57u, TAG_INFLOW));
    return u32(n) + select(0u, 1u, u <= k.inflow_per_step - n);
}

// passes::inflow_on_x_edge
fn inflow_on_x_edge(r_edge: f32) -> bool {
    let ax = abs(k.wind_dir_x) * k.domain_y;
    let ay = abs(k.wind_dir_y) * k.domain_x;
    return r_edge * (ax + ay) < ax;
}

// passes::inflow_point
fn inflow_point(r_edge: f32, r_along: f32) -> vec2<f32> {
    let along = (r_along - 0.5) * 0.998 + 0.5;
    let inset = 0.001 * k.cell_size;
    if (inflow_on_x_edge(r_edge)) {
        return vec2<f32>(select(k.domain_x - inset, inset, k.wind_dir_x > 0.0), along * k.domain_y);
    }
    return vec2<f32>(along * k.domain_x, select(k.domain_y - inset, inset, k.wind_dir_y > 0.0));
}

fn sat_mul4(x: u32) -> u32 { return select(0xffffffffu, x * 4u, x < 0x40000000u); }
fn sat_add(a: u32, b: u32) -> u32 { return select(0xffffffffu, a + b, a <= 0xffffffffu - b); }

// passes::inflow_source: the slot of the grain in flight an incoming grain copies, picked
// among those found in INFLOW_DRAWS uniform draws over the pool's window (inflow_window) with
// probability ∝ its speed across the edge; 0xffffffff if none found flies across it. Runs in
// the inflow dispatch, before this step's launches: a slot read as AIRBORNE is the last
// step's grain.
fn inflow_source(key: u32, on_x_edge: bool) -> u32 {
    // passes::inflow_window
    let n = atomicLoad(&list_counts[LIST_IN_FLIGHT]);
    let cap = min(k.capacity, sat_add(sat_mul4(n), 2u * k.group_count));
    if (cap == 0u) { return 0xffffffffu; }
    var total = 0.0;
    var pick = 0xffffffffu;
    for (var i = 0u; i < INFLOW_DRAWS; i += 1u) {
        let s = min(u32(unit_open0(hash4(key, 8u + 2u * i, 0u, 0u)) * f32(cap)), cap - 1u);
        let q = particles[s];
        if (q.flags != AIRBORNE) { continue; }
        var w: f32;
        if (on_x_edge) {
            w = select(-q.vel.x, q.vel.x, k.wind_dir_x > 0.0);
        } else {
            w = select(-q.vel.y, q.vel.y, k.wind_dir_y > 0.0);
        }
        if (!(w > 0.0)) { continue; }
        total += w;
        if (unit_open0(hash4(key, 9u + 2u * i, 0u, 0u)) * total <= w) { pick = s; }
    }
    return pick;
}

// passes::inflow_one: a grain coming in across an open upwind edge (false: no free slot).
fn inflow_one(step: u32, g: u32, nslots: u32) -> bool {
    let attempt = g_attempts;
    g_attempts += 1u;
    let key = hash4(k.seed, step, g, TAG_BIRTH | TAG_INFLOW | attempt);
    let r_edge = unit_open0(hash4(key, 0u, 0u, 0u));
    let source = inflow_source(key, inflow_on_x_edge(r_edge));
    loop {
        if (g_slot >= nslots) { break; }
        if (particles[g + g_slot * k.group_count].flags == FREE) { break; }
        g_slot += 1u;
    }
    if (g_slot >= nslots) { return false; }
    let s = g + g_slot * k.group_count;
    g_slot += 1u;
    if (source != 0xffffffffu) {
        let q = particles[source];
        particles[s] = Particle(q.pos, ENTERING_COPY, q.vel, key);
        append_active(s);
        return true;
    }
    let xy = inflow_point(r_edge, unit_open0(hash4(key, 1u, 0u, 0u)));
    let v = launch_velocity(k.launch_speed, unit_open0(hash4(key, 2u, 0u, 0u)), unit_open0(hash4(key, 3u, 0u, 0u)));
    // passes::inflow_one: a uniform phase of the (drag-free) hop since its launch upwind.
    let t = unit_open0(hash4(key, 4u, 0u, 0u)) * 2.0 * max(v.z, 0.0) / k.gravity;
    // Its height above the bed there, which advance adds (passes::ENTERING: another group
    // may be launching from that cell in this pass).
    let z_above_bed = (v.z - 0.5 * k.gravity * t) * t;
    particles[s] = Particle(vec3<f32>(xy, z_above_bed), ENTERING, vec3<f32>(v.x, v.y, v.z - k.gravity * t), key);
    append_active(s);
    return true;
}

// Counts of one entrain thread, summed per workgroup, then added once per workgroup instead
// of a global 64-bit atomic per launch (no measurable change on lavapipe's two threads; a
// GPU's thousands of threads serialise on one word).
var<private> e_launches: u32;
var<private> e_throttled: u32;
var<private> e_ejections: u32;
var<private> e_inflow: u32;

fn count_launch(r: u32) {
    if (r == LAUNCH_DONE) { e_launches += 1u; }
    if (r == LAUNCH_NO_SLOT) { e_throttled += 1u; }
}

// The counts of one inflow or entrain thread, zeroed before its work.
fn reset_entrain_counts() {
    e_launches = 0u;
    e_throttled = 0u;
    e_ejections = 0u;
    e_inflow = 0u;
}

// Adds the workgroup's counts (inflow and entrain): one atomic per count and thread, one 64-bit
// add per counter and workgroup. Called in uniform control flow (it holds a barrier).
fn flush_entrain_counts(lid: u32) {
    if (e_inflow > 0u) {
        atomicAdd(&wg_count[C_INFLOW], e_inflow);
        atomicStore(&stats[S_DIRTY], 1u);
    }
    if (e_launches > 0u) {
        atomicAdd(&wg_count[C_LAUNCHES], e_launches);
        atomicStore(&stats[S_DIRTY], 1u);
    }
    if (e_throttled > 0u) { atomicAdd(&wg_count[C_THROTTLED], e_throttled); }
    if (e_ejections > 0u) { atomicAdd(&wg_count[C_EJECTIONS], e_ejections); }
    workgroupBarrier();
    if (lid < N_COUNTERS) {
        add64(counter_index(lid), atomicLoad(&wg_count[lid]));
    }
}

// passes::inflow_group, every group's before entrain (passes::entrain): the incoming grains
// copy grains in flight from any group's slots, which only the last step has written.
@compute @workgroup_size(64)
fn inflow(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let g = thread_index(gid, nwg);
    reset_entrain_counts();
    let step = atomicLoad(&stats[S_STEP]);
    let n = inflow_count(step);
    if (g < k.group_count && n > 0u) {
        let gc = k.group_count;
        var nslots = 0u;
        if (k.capacity > g) { nslots = (k.capacity - g + gc - 1u) / gc; }
        g_slot = 0u;
        g_attempts = 0u;
        // passes::inflow_group: grain j goes to group (j + offset) mod G, the offset drawn per step.
        let off = hash4(k.seed, step, 0x1AF10E58u, TAG_INFLOW) % gc;
        for (var j = (g + gc - off) % gc; j < n; j += gc) {
            if (inflow_one(step, g, nslots)) { e_inflow += 1u; } else { e_throttled += 1u; }
        }
    }
    flush_entrain_counts(lid);
}

@compute @workgroup_size(64)
fn entrain(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let g = thread_index(gid, nwg);
    reset_entrain_counts();
    if (g < k.group_count) { entrain_group(g); }
    flush_entrain_counts(lid);
}

// passes::entrain_group: the launches of group g.
fn entrain_group(g: u32) {
    var launch_prob = k.launch_prob;
    if (FEEDBACK == 1u && atomicLoad(&stats[S_GATE]) == 0u) { launch_prob = 0.0; }
    let wind = launch_prob > 0.0 && k.launch_speed >= k.rest_speed;
    let eject = SPLASH_MODEL == 1u;
    let step = atomicLoad(&stats[S_STEP]);
    if (!wind && !eject) { return; }
    let gc = k.group_count;
    let ncells = (k.cell_count - g + gc - 1u) / gc;
    var nslots = 0u;
    if (k.capacity > g) { nslots = (k.capacity - g + gc - 1u) / gc; }
    g_slot = 0u;
    g_attempts = 0u;
    if (eject) {
      let nw = ejecta_mask_words();
      for (var w = 0u; w < nw; w += 1u) {
        var bits = atomicExchange(&ejecta[3u * k.cell_count + g * nw + w], 0u);
        loop {
            if (bits == 0u) { break; }
            let i = w * 32u + countTrailingZeros(bits);
            bits &= bits - 1u;
            let cell = g + i * gc;
            if (i >= ncells) { continue; }
            let want = atomicLoad(&ejecta[cell]);
            if (want == 0u) { continue; }
            let nc = k.cell_count;
            let at = vec2<u32>(atomicLoad(&ejecta[nc + cell]) / want, atomicLoad(&ejecta[2u * nc + cell]) / want);
            atomicStore(&ejecta[cell], 0u);
            atomicStore(&ejecta[nc + cell], 0u);
            atomicStore(&ejecta[2u * nc + cell], 0u);
            let n = min(want, k.max_launches_per_cell);
            var done = 0u;
            for (var j = 0u; j < n; j += 1u) {
                if (launch_one(step, g, cell, nslots, true, at, 1.0) != LAUNCH_DONE) { break; }
                done += 1u;
            }
            e_ejections += done;
            e_launches += done;
            // Per cell in 64 bits: a full pool can drop more than a u32 workgroup sum holds.
            add64(C_EJECTA_DROPPED, want - done);
        }
      }
    }
    if (!wind) { return; }
    let n_full = u32(floor(launch_prob));
    let frac = launch_prob - f32(n_full);
    if (LAUNCH_FULL == 1u && n_full > 0u) {
        let n = min(n_full, k.max_launches_per_cell);
        for (var i = 0u; i < ncells; i += 1u) {
            let cell = g + i * gc;
            add64(C_THROTTLED, n_full - n); // beyond the per-cell cap (hard inputs): 64-bit
            let share = launch_share(cell);
            if (!(share > 0.0)) { continue; }
            for (var j = 0u; j < n; j += 1u) {
                count_launch(launch_one(step, g, cell, nslots, false, vec2<u32>(0u), share));
            }
        }
    }
    if (frac > 0.0 && k.skip_log < 0.0) {
        var i: f32 = -1.0;
        var e = 0u;
        loop {
            let u = unit_open0(hash4(k.seed, step, g, TAG_SKIP | e));
            e += 1u;
            i += 1.0 + floor(log(u) / k.skip_log);
            if (!(i < f32(ncells))) { break; }
            let cell = g + u32(i) * gc;
            let share = launch_share(cell);
            if (!(share > 0.0)) { continue; }
            count_launch(launch_one(step, g, cell, nslots, false, vec2<u32>(0u), share));
        }
    }
}

fn add_flux(p0: vec3<f32>, p1: vec3<f32>) {
    let along = (p1.x - p0.x) * k.wind_dir_x + (p1.y - p0.y) * k.wind_dir_y;
    let um = i32(clamp(floor(along * 1.0e6 + 0.5), -4194304.0, 4194304.0));
    if (um >= 0) {
        atomicAdd(&wg_count[C_FLUX_POS], u32(um));
    } else {
        atomicAdd(&wg_count[C_FLUX_NEG], u32(-um));
    }
}

// ---------- advance: flight, landing, rebound/splash (reads the bed, never writes it) ----------

fn is_finite3(v: vec3<f32>) -> bool {
    // NaN fails every comparison; |inf| fails the bound.
    return all(abs(v) <= vec3<f32>(3.4e38));
}

// ---------- active lists: advance, impact and deposit run over the grains they concern ----------
//
// lists[cur·cap ..] holds the slots in flight this step (cur = list_counts[LIST_CUR]): entrain appends what
// it launches, advance appends the grains still flying to the other list, the grains that
// came to rest to lists[2·cap ..], which deposit reads, and the grains that landed to
// lists[3·cap ..], which impact reads (and appends to the first two). Appends come in any
// order, which changes no result: every grain's step reads only its own slot and the bed,
// and everything it adds to shared words is an integer sum. size_advance and size_impact
// size the indirect dispatches.

fn list_cur() -> u32 { return atomicLoad(&list_counts[LIST_CUR]); }

fn append_active(s: u32) {
    let cur = list_cur();
    let idx = atomicAdd(&list_counts[cur], 1u);
    lists[cur * k.capacity + idx] = s;
}

// Indirect arguments: advance's workgroups (0..3), deposit's (3..6), impact's (6..9).
@group(1) @binding(1) var<storage, read_write> list_args: array<u32, 9>;

@compute @workgroup_size(1)
fn size_advance() {
    atomicStore(&list_counts[LIST_ADVANCED], 1u);
    let n = atomicLoad(&list_counts[list_cur()]);
    let groups = (n + WG - 1u) / WG;
    list_args[0] = min(groups, 65535u);
    list_args[1] = max((groups + 65534u) / 65535u, 1u);
    list_args[2] = 1u;
    list_args[3] = min((n + WG * DEPOSIT_PER_THREAD - 1u) / (WG * DEPOSIT_PER_THREAD), 65535u);
    list_args[4] = 1u;
    list_args[5] = 1u;
}

var<workgroup> wg_keep: atomic<u32>;
var<workgroup> wg_rest: atomic<u32>;
var<workgroup> wg_land: atomic<u32>;
var<workgroup> wg_base: vec3<u32>;

// Lists slot s by its fate after advance or impact: AIRBORNE → the next step's flight list,
// RESTING → the resting list (deposit), LANDED → the impact list; FREE → none. One workgroup
// atomic per grain, one global atomic per workgroup and list. Uniform control flow only.
fn append_by_fate(fate: u32, s: u32, lid: u32, cur: u32) {
    var slot_in_wg = 0u;
    if (fate == AIRBORNE) { slot_in_wg = atomicAdd(&wg_keep, 1u); }
    if (fate == RESTING) { slot_in_wg = atomicAdd(&wg_rest, 1u); }
    if (fate == LANDED) { slot_in_wg = atomicAdd(&wg_land, 1u); }
    workgroupBarrier();
    if (lid == 0u) {
        let nk = atomicLoad(&wg_keep);
        let nr = atomicLoad(&wg_rest);
        let nl = atomicLoad(&wg_land);
        var bk = 0u;
        var br = 0u;
        var bl = 0u;
        if (nk > 0u) { bk = atomicAdd(&list_counts[cur ^ 1u], nk); }
        if (nr > 0u) { br = atomicAdd(&list_counts[LIST_REST], nr); }
        if (nl > 0u) { bl = atomicAdd(&list_counts[LIST_IMPACT], nl); }
        wg_base = vec3<u32>(bk, br, bl);
    }
    workgroupBarrier();
    let base = wg_base;
    if (fate == AIRBORNE) { lists[(cur ^ 1u) * k.capacity + base.x + slot_in_wg] = s; }
    if (fate == RESTING) { lists[2u * k.capacity + base.y + slot_in_wg] = s; }
    if (fate == LANDED) { lists[3u * k.capacity + base.z + slot_in_wg] = s; }
}

@compute @workgroup_size(64)
fn advance(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(gid, nwg);
    let step = atomicLoad(&stats[S_STEP]);
    let cur = list_cur();
    let listed = t < atomicLoad(&list_counts[cur]);
    var s = 0u;
    if (listed) { s = lists[cur * k.capacity + t]; }
    if (lid == 0u) {
        // The workgroup's particle-steps: its listed threads (one store, not an atomic per grain).
        let n = atomicLoad(&list_counts[cur]);
        atomicStore(&wg_count[C_PARTICLE_STEPS], min(n - min(n, t), WG));
    }
    if (listed) {
        var part = particles[s];
        if (part.flags == ENTERING) {
            part.pos.z += surface_m(cell_of(part.pos));
            part.flags = AIRBORNE;
        }
        if (OPEN_EDGES == 1u && part.flags == ENTERING_COPY) {
            // passes::advance_one: the copied grain's height over its own bed, now at the entry point.
            let h = max(part.pos.z - surface_m(cell_of(part.pos)), 0.0);
            let xy = inflow_point(unit_open0(hash4(part.key, 0u, 0u, 0u)), unit_open0(hash4(part.key, 1u, 0u, 0u)));
            part.pos = vec3<f32>(xy, 0.0);
            part.pos.z = surface_m(cell_of(part.pos)) + h;
            part.flags = AIRBORNE;
        }
        let p0 = part.pos;
        let v0 = part.vel;
        let c0 = cell_of(p0);
        let zc0 = surface_m(c0);
        var env = env_of(c0);
        env.fb = feedback_at(p0.x, p0.y);
        let st = flight_step(p0, v0, env, k.dt);
        var p1 = st.p;
        var v1 = st.v;
        if (!(is_finite3(p1) && is_finite3(v1))) {
            atomicAdd(&wg_count[C_NONFINITE], 1u);
            particles[s].flags = RESTING;
        } else {
            if (FEEDBACK == 1u) {
                let dv = (v1.x - v0.x) * k.wind_dir_x + (v1.y - v0.y) * k.wind_dir_y;
                let bin = feedback_bin(0.5 * (p0.z + p1.z) - zc0);
                let units = i32(clamp(floor(dv * 1.0e6 + 0.5), -2.0e7, 2.0e7));
                if (FB_TILED == 0u) {
                    atomicAdd(&wg_drag[bin], units);
                } else {
                    // Tiles: a workgroup's grains fly over many tiles, so each adds its own.
                    add_signed64(FBW_DRAG + 2u * (feedback_tile(p0.x, p0.y) * FB_BINS + bin), units);
                }
            }
            var w1 = vec3<f32>(fold(p1.x, k.domain_x), fold(p1.y, k.domain_y), p1.z);
            var trapped = false;
            if (VEGETATION == 1u) {
                let cw = cell_of(w1);
                let pid = plant_of_cell[cw];
                if (pid >= 0) {
                    let pl = plants[u32(pid)];
                    let ox = offset(w1.x - pl.x, k.domain_x);
                    let oy = offset(w1.y - pl.y, k.domain_y);
                    let dist = sqrt(ox * ox + oy * oy);
                    if (dist < pl.radius && p1.z < surface_m(cw) + pl.height) {
                        if (pl.kind == 0u) {
                            var nx = -k.wind_dir_x;
                            var ny = -k.wind_dir_y;
                            if (dist > 1e-6) { nx = ox / dist; ny = oy / dist; }
                            let push = pl.radius * 1.001 - dist;
                            p1.x += nx * push;
                            p1.y += ny * push;
                            let vn = v1.x * nx + v1.y * ny;
                            if (vn < 0.0) {
                                let tx = v1.x - vn * nx;
                                let ty = v1.y - vn * ny;
                                v1.x = tx * k.tangential_restitution - vn * k.normal_restitution * nx;
                                v1.y = ty * k.tangential_restitution - vn * k.normal_restitution * ny;
                            }
                            atomicAdd(&wg_count[C_PLANT_COLLISIONS], 1u);
                            w1 = vec3<f32>(fold(p1.x, k.domain_x), fold(p1.y, k.domain_y), p1.z);
                        } else {
                            let s_len = length(p1 - p0);
                            if (grain_draw(part.key, step, 3u) <= 1.0 - exp(-pl.trap_per_m * s_len)) {
                                atomicAdd(&wg_count[C_PLANT_TRAPS], 1u);
                                add_flux(p0, p1);
                                particles[s].pos = vec3<f32>(w1.x, w1.y, max(w1.z, surface_m(cw)));
                                particles[s].vel = vec3<f32>(0.0);
                                particles[s].flags = RESTING;
                                trapped = true;
                            }
                        }
                    }
                }
            }
          if (!trapped) {
            let zb1 = surface_bilinear(w1.x, w1.y);
            let f = landing_fraction(p0, p1, zb1, zc0);
            let landed = f >= 0.0;
            if (landed && f < 1.0) {
                p1 = p0 + (p1 - p0) * f;
                v1 = v0 + (v1 - v0) * f;
                w1 = vec3<f32>(fold(p1.x, k.domain_x), fold(p1.y, k.domain_y), p1.z);
            }
            add_flux(p0, p1);
            // Flew out across an open edge: gone, counted (its flux inside is counted above).
            let gone = OPEN_EDGES == 1u && outside(p1);
            if (gone) { atomicAdd(&wg_count[C_OUTFLOW], 1u); }
            p1 = w1;
            var flags = AIRBORNE;
            // The landing itself (rebound, rest or splash) runs in `impact`, over the
            // grains that landed: here it would run masked for every vector in which
            // any lane lands (most of them), there only for the grains that did.
            if (landed && !gone) { flags = LANDED; }
            if (gone) { flags = FREE; }
            part.pos = p1;
            part.vel = v1;
            part.flags = flags;
            particles[s] = part;
          }
        }
    }
    var fate = FREE;
    if (listed) { fate = particles[s].flags; }
    append_by_fate(fate, s, lid, cur);
    if (lid < N_COUNTERS) {
        add64(counter_index(lid), atomicLoad(&wg_count[lid]));
    }
    if (FEEDBACK == 1u && lid < FB_BINS) {
        add_signed64(FBW_DRAG + 2u * lid, atomicLoad(&wg_drag[lid]));
    }
}

// ---------- impact: the landings advance found (rebound, rest, splash) ----------
//
// passes::land_one. advance leaves each grain that reached the bed at its landing point
// (folded) with its landing velocity and flag LANDED, and lists it in lists[3·cap ..];
// impact runs this over that list. Split from advance so the landing's branches (the bed
// slope, the splash draws and its atomics) run for the landed grains only, not masked for
// every grain of a vector in which any lane lands — on lavapipe's 8 lanes most vectors hold a
// landing, on a GPU's 32 nearly all (the wavefront split of Laine, Karras & Aila 2013,
// "Megakernels considered harmful", HPG). The same arithmetic in the same order as before
// the split, so the results are bit-identical.
struct Landing {
    p: vec3<f32>,
    v: vec3<f32>,
    flags: u32,
}

fn land(part: Particle, step: u32) -> Landing {
    var p1 = part.pos;
    var v1 = part.vel;
    var flags = AIRBORNE;
    let xy1 = cell_xy(p1);
    let c1 = u32(xy1.y) * k.width + u32(xy1.x);
    let sg = surface_grad(p1.x, p1.y);
    p1.z = sg.x;
    // The splash meets the mean bed; the roll settles the grain on the cells under it.
    let slope = bed_slope(p1.x, p1.y, sg.y, sg.z);
    let n = normal_of(slope.x, slope.y);
    if (dot(v1, n) < 0.0 && SPLASH_MODEL == 1u) {
        // passes::literature_impact
        let sp = length(v1);
        let vn = dot(v1, n);
        let sin_t = clamp(-vn / max(sp, 1e-12), 1e-3, 1.0);
        // The impact's angle to the horizontal, for the ejecta number below (taken here:
        // v1 becomes the rebound's velocity before the ejecta are asked for).
        let sin_h = clamp(-v1.z / max(sp, 1e-12), 1e-3, 1.0);
        let vt = v1 - n * vn;
        let p_reb = k.rebound_max * (1.0 - exp(-k.rebound_rate * sp));
        var out_sq = 0.0;
        var rests = true;
        var vr = vec3<f32>(0.0);
        if (grain_draw(part.key, step, 1u) <= p_reb) {
            let vout = rebound_restitution(sin_t) * sp;
            if (vout >= k.rest_speed) {
                let ez = REBOUND_EZ0 / sin_t - REBOUND_EZ1;
                let vz = clamp(ez * -vn, 0.0, vout * 0.9961947);
                let vh = sqrt(max(vout * vout - vz * vz, 0.0));
                let tl = length(vt);
                var th = vec3<f32>(k.wind_dir_x, k.wind_dir_y, 0.0);
                if (tl > 1e-9) { th = vt * (1.0 / tl); }
                let turn = (2.0 * grain_draw(part.key, step, 5u) - 1.0) * k.rebound_lateral_spread;
                th = th * cos(turn) + cross_cpu(n, th) * sin(turn);
                vr = th * vh + n * vz;
                out_sq = vout * vout;
                rests = false;
            }
        }
        atomicAdd(&wg_count[C_IMPACTS], 1u);
        if (rests) {
            flags = RESTING;
            v1 = vec3<f32>(0.0);
            p1 = roll_downslope(p1, sg.y, sg.z);
        } else {
            atomicAdd(&wg_count[C_REBOUNDS], 1u);
            v1 = vr;
        }
        if (atomicLoad(&sand[c1]) >= i32(k.quanta_per_grain)) {
            // passes::impact_energy_loss: the flat-bed number scaled by the energy the
            // impactor leaves in the bed at the angle to the local bed over that at the angle
            // to the horizontal.
            let nbar = k.ejecta_per_speed * sp * impact_energy_loss(sin_t) / max(impact_energy_loss(sin_h), 1e-3);
            var ne = floor(nbar);
            if (grain_draw(part.key, step, 4u) <= nbar - ne) { ne += 1.0; }
            let budget = max(floor((sp * sp - out_sq) / k.ejecta_energy), 0.0);
            let nn = u32(min(min(ne, budget), 64.0));
            if (nn > 0u) {
                atomicAdd(&wg_count[C_SPLASHES], 1u);
                atomicAdd(&wg_count[C_EJECTA_REQUESTED], nn);
                if (atomicAdd(&ejecta[c1], nn) == 0u) { mark_ejecta_cell(c1); }
                atomicAdd(&ejecta[k.cell_count + c1], nn * impact_point_units(p1.x));
                atomicAdd(&ejecta[2u * k.cell_count + c1], nn * impact_point_units(p1.y));
            }
        }
    } else if (dot(v1, n) < 0.0) {
        // impact_response()
        let vn = dot(v1, n);
        let vt = v1 - n * vn;
        var vn1 = -vn * k.normal_restitution;
        var vt1 = vt * k.tangential_restitution;
        if (vn1 < k.rest_speed) { vn1 = 0.0; }
        if (length(vt1) < k.rest_speed) { vt1 = vec3<f32>(0.0); }
        if (vn1 == 0.0) {
            if (all(vt1 == vec3<f32>(0.0))) {
                atomicAdd(&wg_count[C_IMPACTS], 1u);
                flags = RESTING;
                v1 = vec3<f32>(0.0);
                p1 = roll_downslope(p1, sg.y, sg.z);
            } else {
                v1 = vt1;
            }
        } else {
            atomicAdd(&wg_count[C_IMPACTS], 1u);
            let vr = vt1 + n * vn1;
            let p_reb = k.rebound_max * (1.0 - exp(-k.rebound_rate * length(v1)));
            if (grain_draw(part.key, step, 1u) <= p_reb || atomicLoad(&sand[c1]) < i32(k.quanta_per_grain)) {
                atomicAdd(&wg_count[C_REBOUNDS], 1u);
                v1 = vr;
            } else {
                atomicAdd(&wg_count[C_SPLASHES], 1u);
                let sp = length(vr);
                let hl = sqrt(vt1.x * vt1.x + vt1.y * vt1.y);
                var hx = k.wind_dir_x;
                var hy = k.wind_dir_y;
                if (hl > 0.0) { hx = vt1.x / hl; hy = vt1.y / hl; }
                let alpha = k.angle_min + grain_draw(part.key, step, 2u) * k.angle_span;
                let sa = sin(alpha);
                let ca = cos(alpha);
                v1 = vec3<f32>(sp * ca * hx, sp * ca * hy, sp * sa);
            }
        }
    }
    return Landing(p1, v1, flags);
}

// Sizes impact's dispatch by the landed list.
@compute @workgroup_size(1)
fn size_impact() {
    let groups = (atomicLoad(&list_counts[LIST_IMPACT]) + WG - 1u) / WG;
    list_args[6] = min(groups, 65535u);
    list_args[7] = max((groups + 65534u) / 65535u, 1u);
    list_args[8] = 1u;
}

@compute @workgroup_size(64)
fn impact(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(gid, nwg);
    let step = atomicLoad(&stats[S_STEP]);
    var fate = FREE;
    var s = 0u;
    if (t < atomicLoad(&list_counts[LIST_IMPACT])) {
        s = lists[3u * k.capacity + t];
        var part = particles[s];
        let l = land(part, step);
        part.pos = l.p;
        part.vel = l.v;
        part.flags = l.flags;
        particles[s] = part;
        fate = l.flags;
    }
    append_by_fate(fate, s, lid, list_cur());
    if (lid < N_COUNTERS) {
        add64(counter_index(lid), atomicLoad(&wg_count[lid]));
    }
}

// Every tile's bound reset to its cells' highest surface (one thread per tile), at every
// collapse step: launches only lower the bed, so between rebuilds the bounds drift high.
@compute @workgroup_size(64)
fn bed_tiles_rebuild(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    if (!bed_tiles_on()) { return; }
    let t = thread_index(gid, nwg);
    let ntx = k.width >> BED_TILE_SHIFT;
    if (t >= ntx * (k.height >> BED_TILE_SHIFT)) { return; }
    let x0 = (t % ntx) << BED_TILE_SHIFT;
    let y0 = (t / ntx) << BED_TILE_SHIFT;
    var top = 0;
    for (var y = 0u; y < (1u << BED_TILE_SHIFT); y++) {
        let row = (y0 + y) * k.width + x0;
        for (var x = 0u; x < (1u << BED_TILE_SHIFT); x++) {
            top = max(top, surface_q(row + x));
        }
    }
    atomicStore(&bed_tile_max[t], u32(top));
}

// ---------- deposit: resting grains become quanta ----------

// Resting grains per deposit thread (at most: the dispatch is sized by the active list).
const DEPOSIT_PER_THREAD: u32 = 8u;

@compute @workgroup_size(64)
fn deposit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    // Sized by size_advance from the active list (the resting list is never longer), with
    // DEPOSIT_PER_THREAD grains per thread: most steps rest a few percent of the grains in
    // flight, and on lavapipe each workgroup costs ~1 µs whether it has work or not. No
    // barrier and no workgroup sum: one global add per resting grain.
    let stride = nwg.x * nwg.y * WG;
    let n = atomicLoad(&list_counts[LIST_REST]);
    for (var t = thread_index(gid, nwg); t < n; t += stride) {
        let s = lists[2u * k.capacity + t];
        let c = cell_of(particles[s].pos);
        atomicAdd(&sand[c], i32(k.quanta_per_grain));
        raise_bed_tile(c);
        particles[s].flags = FREE;
        add64(C_DEPOSITS, 1u);
        atomicStore(&stats[S_DIRTY], 1u);
    }
}

// ---------- collapse: conservative integer edge fluxes ----------

fn edge_flux(h_from: i32, h_to: i32, s_from: i32, allowed: i32, w: i32) -> i32 {
    let ex = h_from - h_to - allowed;
    if (ex <= 0) { return 0; }
    let f = (ex / COLLAPSE_DEN) * w + ((ex % COLLAPSE_DEN) * w) / COLLAPSE_DEN;
    return min(f, s_from / 8);
}

// Collapse runs on a 2-D grid of 8×8 workgroups (thread = cell (x, y)), so no thread divides.
@compute @workgroup_size(8, 8)
fn collapse_flux(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= k.width || gid.y >= k.height) { return; }
    let i = gid.y * k.width + gid.x;
    if (is_trunk(i)) { delta[i] = 0; return; }
    let w = i32(k.width);
    let h = i32(k.height);
    let x = i32(gid.x);
    let y = i32(gid.y);
    let hi = surface_q(i);
    let si = atomicLoad(&sand[i]);
    var offs = array<vec2<i32>, 8>(
        vec2<i32>(1, 0), vec2<i32>(-1, 0), vec2<i32>(0, 1), vec2<i32>(0, -1),
        vec2<i32>(1, 1), vec2<i32>(-1, 1), vec2<i32>(1, -1), vec2<i32>(-1, -1));
    var net = 0;
    for (var n = 0; n < 8; n += 1) {
        let o = offs[n];
        if (OPEN_EDGES == 1u && (x + o.x < 0 || x + o.x >= w || y + o.y < 0 || y + o.y >= h)) { continue; }
        let jx = wrap_index(x + o.x, w);
        let jy = wrap_index(y + o.y, h);
        let j = u32(jy * w + jx);
        if (is_trunk(j)) { continue; }
        var allowed = k.allowed_diag_q;
        var wt = COLLAPSE_W_DIAG;
        if (n < 4) { allowed = k.allowed_axis_q; wt = COLLAPSE_W_AXIS; }
        let hj = surface_q(j);
        net += edge_flux(hj, hi, atomicLoad(&sand[j]), allowed, wt) - edge_flux(hi, hj, si, allowed, wt);
    }
    delta[i] = net;
}

@compute @workgroup_size(8, 8)
fn collapse_apply(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    if (gid.x < k.width && gid.y < k.height) {
        let i = gid.y * k.width + gid.x;
        let d = delta[i];
        if (d != 0) {
            atomicAdd(&sand[i], d);
            if (d > 0) { raise_bed_tile(i); }
            atomicAdd(&wg_count[C_COLLAPSE_MOVED], u32(abs(d)));
        }
    }
    workgroupBarrier();
    if (lid == 0u) {
        let m = atomicLoad(&wg_count[C_COLLAPSE_MOVED]);
        add64(C_COLLAPSE_MOVED, m);
        if (m > 0u) { atomicStore(&stats[S_DIRTY], 1u); }
        if (gid.x == 0u && gid.y == 0u) { add64(C_COLLAPSE_ITERS, 1u); }
    }
}

// ---------- bookkeeping ----------

@group(1) @binding(0) var<storage, read_write> collapse_args: array<u32, 3>;

// Sizes the next collapse iteration's indirect dispatch: zero workgroups when nothing changed
// since the last iteration (a clean bed is a fixed point), so a quiet bed costs ~nothing.
@compute @workgroup_size(1)
fn collapse_gate() {
    let dirty = atomicExchange(&stats[S_DIRTY], 0u);
    if (dirty != 0u) {
        collapse_args[0] = (k.width + 7u) / 8u;
        collapse_args[1] = (k.height + 7u) / 8u;
    } else {
        collapse_args[0] = 0u;
        collapse_args[1] = 1u;
    }
    collapse_args[2] = 1u;
}

// Ends a step; with the wind feedback on, folds the step's drag sums into each tile's
// smoothed stresses and rewrites its wind ratios and bed shear, then the field's launch gate
// (some tile open) and mean bed shear (feedback::FeedbackState::step). One workgroup; thread
// lid handles tiles lid, lid + 64, ...
var<workgroup> wg_shear: array<f32, 64>;
var<workgroup> wg_open: atomic<u32>;

@compute @workgroup_size(64)
fn end_step(@builtin(local_invocation_index) lid: u32) {
    end_one_step(lid);
}

// Several steps of a field with nothing in flight and no launches (gpu::record_steps batches
// them between collapse steps): the number of steps is the dispatch's workgroup count, and
// workgroup 0 ends them one after the other — the same sequence of end_step bodies, one
// dispatch instead of one per step (an idle field's cost is its dispatches).
@compute @workgroup_size(64)
fn end_idle_steps(@builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>,
                  @builtin(num_workgroups) nwg: vec3<u32>) {
    if (wid.x != 0u || wid.y != 0u) { return; }
    for (var i = 0u; i < nwg.x; i += 1u) {
        end_one_step(lid);
        workgroupBarrier();
        storageBarrier();
    }
}

fn end_one_step(lid: u32) {
    if (lid == 0u) {
        atomicStore(&wg_open, 0u);
        atomicAdd(&stats[S_STEP], 1u);
        // If advance ran, the list it flew is spent and the other one (the grains still
        // flying) is the next step's; otherwise the grains in flight stay where they are.
        if (atomicExchange(&list_counts[LIST_ADVANCED], 0u) == 1u) {
            let cur = list_cur();
            atomicStore(&list_counts[cur], 0u);
            atomicStore(&list_counts[LIST_REST], 0u);
            atomicStore(&list_counts[LIST_IMPACT], 0u);
            atomicStore(&list_counts[LIST_CUR], cur ^ 1u);
        }
        atomicStore(&list_counts[LIST_IN_FLIGHT], atomicLoad(&list_counts[list_cur()]));
    }
    workgroupBarrier(); // wg_open is reset before any tile sets it
    if (FEEDBACK != 1u) { return; }
    let tiles = k.fb_tiles_x * k.fb_tiles_y;
    let ln_r = log(FB_RATIO);
    var shear_sum = 0.0;
    for (var tile = lid; tile < tiles; tile += 64u) {
        // A sheltered tile's air carries ρa (f u*)² (f: its mean baked wind factor).
        let f_t = bitcast<f32>(atomicLoad(&stats[FBW_FACTOR + tile]));
        let us = f_t * k.u_star;
        let tau = k.air_density * us * us;
        var tau_b: array<f32, 32>;
        for (var i = 0u; i < FB_BINS; i += 1u) {
            let w = FBW_DRAG + 2u * (tile * FB_BINS + i);
            let lo = atomicExchange(&stats[w], 0u);
            let hi = atomicExchange(&stats[w + 1u], 0u);
            let sum = f32(bitcast<i32>(hi)) * 4294967296.0 + f32(lo);
            var t = bitcast<f32>(atomicLoad(&stats[FBW_TAU + tile * FB_BINS + i]));
            t += k.feedback_alpha * (sum * k.feedback_tau_scale - t);
            atomicStore(&stats[FBW_TAU + tile * FB_BINS + i], bitcast<u32>(t));
            tau_b[i] = t;
        }
        var above = 0.0;
        var uf: array<f32, 32>;
        for (var j = 0; j < 32; j += 1) {
            let i = 31 - j;
            above += max(tau_b[i], 0.0);
            uf[i] = sqrt(max(tau - above, 1.0e-6 * tau) / k.air_density);
        }
        atomicStore(&stats[FBW_SHEAR + tile], bitcast<u32>(uf[0]));
        shear_sum += uf[0];
        // feedback.rs: a cell's fed shear is f_c/f_t of the tile's, f_c ≤ k.max_cell_factor.
        if (uf[0] * k.max_cell_factor > k.fluid_threshold * f_t) { atomicStore(&wg_open, 1u); }
        var z = FB_Z_MIN;
        var u = 0.0;
        if (z > k.z0) { u = (uf[0] / KARMAN) * log(z / k.z0); }
        for (var i = 0u; i < FB_BINS; i += 1u) {
            var base = 0.0;
            if (z > k.z0) { base = (us / KARMAN) * log(z / k.z0); }
            var r = uf[i] / max(us, 1.0e-12);
            if (base > 0.0) { r = u / base; }
            atomicStore(&stats[FBW_RATIO + tile * FB_BINS + i], bitcast<u32>(r));
            u += (uf[i] / KARMAN) * ln_r;
            z *= FB_RATIO;
        }
    }
    wg_shear[lid] = shear_sum;
    workgroupBarrier();
    if (lid == 0u) {
        var total = 0.0;
        for (var t = 0u; t < 64u; t += 1u) { total += wg_shear[t]; }
        atomicStore(&stats[S_BED_SHEAR], bitcast<u32>(total / f32(tiles)));
        atomicStore(&stats[S_GATE], atomicLoad(&wg_open));
    }
}

// feedback::tile_wind_factors after the GPU wind bake (`wind_bake.wgsl`, copied into
// wind_cells): per feedback tile, the mean baked wind factor of the cells whose centre lies
// in it, into FBW_FACTOR (end_step's sheltered air); and S_LAUNCHABLE if any of them can
// launch (WindField::can_launch). One workgroup per tile; the CPU's mean
// is f64 in row order, this one f32 partial sums in a fixed order (same within rounding,
// the same every run).
@compute @workgroup_size(64)
fn tile_wind_factors(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = wid.x;
    if (tile >= k.fb_tiles_x * k.fb_tiles_y) { return; }
    let x0 = first_cell_of_tile(tile % k.fb_tiles_x, k.fb_tiles_x, k.fb_scale_x, k.width);
    let x1 = first_cell_of_tile(tile % k.fb_tiles_x + 1u, k.fb_tiles_x, k.fb_scale_x, k.width);
    let y0 = first_cell_of_tile(tile / k.fb_tiles_x, k.fb_tiles_y, k.fb_scale_y, k.height);
    let y1 = first_cell_of_tile(tile / k.fb_tiles_x + 1u, k.fb_tiles_y, k.fb_scale_y, k.height);
    let nx = x1 - x0;
    let count = nx * (y1 - y0);
    var s = 0.0;
    var launchable = false;
    for (var j = lid; j < count; j += 64u) {
        let c = wind_cells[(y0 + j / nx) * k.width + x0 + j % nx];
        s += c.x;
        launchable = launchable || c.z > 0.0;
    }
    if (launchable) { atomicStore(&stats[S_LAUNCHABLE], 1u); }
    wg_shear[lid] = s;
    workgroupBarrier();
    if (lid == 0u) {
        var total = 0.0;
        for (var t = 0u; t < 64u; t += 1u) { total += wg_shear[t]; }
        var f = 1.0;
        if (count > 0u) { f = total / f32(count); }
        atomicStore(&stats[FBW_FACTOR + tile], bitcast<u32>(f));
    }
}

// The first of `cells` cells along an axis whose tile is `t` or later (`cells` if none): an
// estimate from the tile edge, then stepped to the exact cell with the tile of the cell's
// centre (monotone in c), so the spans of the tiles cover every cell once, as the CPU assigns
// them (`feedback::tile_wind_factors` takes `feedback_tile` at each cell's centre).
fn first_cell_of_tile(t: u32, tiles: u32, scale: f32, cells: u32) -> u32 {
    if (t == 0u) { return 0u; }
    if (t >= tiles) { return cells; }
    var c = u32(clamp(ceil(f32(t) / (k.cell_size * scale) - 0.5), 0.0, f32(cells)));
    loop {
        if (c > 0u && feedback_tile_axis((f32(c - 1u) + 0.5) * k.cell_size, scale, tiles) >= t) { c -= 1u; } else { break; }
    }
    loop {
        if (c < cells && feedback_tile_axis((f32(c) + 0.5) * k.cell_size, scale, tiles) < t) { c += 1u; } else { break; }
    }
    return c;
}

// The render field: surface (m), sand depth (m), wind-speed factor and the surface change
// against a reference that relaxes towards the surface with time scale τ (so erosion and
// deposition of the last τ seconds show, whatever the frame rate).
@compute @workgroup_size(64)
fn write_heights(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = thread_index(gid, nwg);
    if (i >= k.cell_count) { return; }
    let z = surface_m(i);
    let r = surface_ref[i];
    let change = z - r;
    surface_ref[i] = r + render_params.x * change;
    var wind = 1.0;
    if (VEGETATION == 1u) { wind = wind_cells[i].x; }
    let depth = f32(atomicLoad(&sand[i])) * k.quantum_m;
    textureStore(field_tex, vec2<u32>(i % k.width, i / k.width), vec4<f32>(z, depth, wind, change));
}

// sculpt::apply_sculpt: one thread per requested cell (one entry per cell, so no two threads
// touch the same column); positive changes add up to the column limit, negative ones take at
// most the sand present. Both are counted.
@compute @workgroup_size(64)
fn sculpt(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = thread_index(gid, nwg);
    if (t >= bitcast<u32>(render_params.y)) { return; }
    let e = sculpt_list[t];
    let i = u32(e.x);
    if (i >= k.cell_count) { return; }
    let d = e.y;
    let s = atomicLoad(&sand[i]);
    if (d > 0) {
        let add = min(d, max(MAX_COLUMN_QUANTA - (bedrock[i] + s), 0));
        atomicAdd(&sand[i], add);
        raise_bed_tile(i);
        add64(C_SCULPT_ADDED, u32(add));
    } else if (d < 0) {
        let take = min(-d, s);
        atomicSub(&sand[i], take);
        add64(C_SCULPT_REMOVED, u32(take));
    }
}

// edit::apply_moves, first half: one thread per source cell (no cell is a source twice in a
// frame) gives at most what it holds to its move's total.
@compute @workgroup_size(64)
fn edit_take(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = thread_index(gid, nwg);
    if (t >= bitcast<u32>(render_params.z)) { return; }
    let e = sculpt_list[bitcast<u32>(render_params.y) + t];
    let i = u32(e.x);
    if (i >= k.cell_count) { return; }
    let take = clamp(e.y, 0, atomicLoad(&sand[i]));
    atomicSub(&sand[i], take);
    atomicAdd(&stats[S_EDIT_GIVEN + u32(e.z)], u32(take));
}

// edit::apply_moves, second half (edit::shares): one thread per destination takes
// quotient × weight of its move's total, plus one quantum per weight unit of the remainder
// that falls on it in list order.
@compute @workgroup_size(64)
fn edit_give(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = thread_index(gid, nwg);
    if (t >= bitcast<u32>(render_params.w)) { return; }
    let e = sculpt_list[bitcast<u32>(render_params.y) + bitcast<u32>(render_params.z) + t];
    let i = u32(e.x);
    if (i >= k.cell_count) { return; }
    let g = u32(e.w);
    let total = atomicLoad(&stats[S_EDIT_GIVEN + g]);
    let w_all = atomicLoad(&stats[S_EDIT_WEIGHT + g]);
    if (w_all == 0u) { return; }
    let w = u32(e.y);
    let cum = u32(e.z);
    let q = total / w_all;
    let r = total % w_all;
    var extra = 0u;
    if (r > cum) { extra = min(r - cum, w); }
    let give = q * w + extra;
    atomicAdd(&sand[i], i32(give));
    raise_bed_tile(i);
    add64(C_EDIT_MOVED, give);
}
