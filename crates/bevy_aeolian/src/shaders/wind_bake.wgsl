// The wind field of a set of plants, baked on the GPU. Dispatched by `wind_bake.rs`; the CPU
// twin is `aeolian_model::vegetation::WindBaker` (same cells, same fixed-point sums, f64 there
// and f32 here). Four passes:
//   splat_wakes  each plant (entry) adds ± its −ln(wind factor) terms over its wake box (a
//                trunk's include its near field's speed-up, negative) to a
//                per-cell 64-bit fixed-point sum (atomic lo/hi: the sum is exact and does not
//                depend on the order, so a moved plant is taken out and put back exactly);
//   cover_nodes  each cover node adds ± the biweight frontal-area terms (Σ w b h, 64-bit
//                fixed point, one thread per node, no atomics) of the entries whose window
//                reaches its tile of nodes (`cover_bins`);
//   footprints   every live plant (one thread each) marks its trunk cells and claims the
//                cells of its disc for the cell → plant map (lowest index wins, as on the CPU);
//   finish       every cell's (a re-bake: the changed plants' box's) wind factor (the wakes'
//                times the drag partition's R_t),
//                z0 (the sand's), launch ratio (open sand's launch rate at the local u*) and flags.

struct Grid {
    width: u32,
    height: u32,
    open: u32,
    ratio_nodes: u32,
    node_mx: u32,
    node_my: u32,
    entries: u32,
    plants: u32,
    dx: f32,
    wx: f32,
    wy: f32,
    window: f32,
    node_sx: f32,
    node_sy: f32,
    window_area: f32,
    z0_bare: f32,
    u_star: f32,
    u_t: f32,
    ratio_du: f32,
    ratio_taper: u32,
    cover_entries: u32,
    // The cells the finish writes: columns finish_x0 + [0, finish_w), rows finish_y0 + the
    // dispatch's y, wrapped (the whole field, or a re-bake's changed box).
    finish_x0: i32,
    finish_y0: i32,
    finish_w: u32,
    // A narrowed re-bake's footprint box (columns foot_x0 + [0, foot_w), rows foot_y0 +
    // [0, foot_h), wrapped) and the foot_plants plants of foot_list that can reach it.
    foot_x0: i32,
    foot_y0: i32,
    foot_w: u32,
    foot_h: u32,
    foot_plants: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
    // vegetation::LaunchRatioTable: the ratio at u_t + j ratio_du, j < ratio_nodes.
    launch_ratio: array<vec4<f32>, 5>,
}

struct Plant {
    cell: vec2<i32>,
    frac: vec2<f32>,
    pos: vec2<f32>,
    radius: f32,
    height: f32,
    breadth: f32,
    cd: f32,
    canopy_log: f32,
    length: f32,
    b_end: f32,
    trunk: u32,
    index: u32,
    sign: i32,
    // vegetation::near_lee_deficit, placed by the CPU (a constant of the plant).
    near_lee: f32,
    wake_box: vec4<i32>,
    foot_box: vec4<i32>,
}

@group(0) @binding(0) var<uniform> grid: Grid;
// Plants to splat, signed (a full bake: all, +1; a re-bake: the changed ones' old −1, new +1).
@group(0) @binding(1) var<storage, read> entries: array<Plant>;
// All live plants, for the footprints.
@group(0) @binding(2) var<storage, read> plants: array<Plant>;
// The entries as the cover nodes need them: (x, y, b h, 0) in m, m²; b h < 0 for sign −1.
@group(0) @binding(8) var<storage, read> entry_cover: array<vec4<f32>>;
// vegetation::cover_bins: [tiles along x, tiles + 1 offsets, entry indices] — the entries
// whose window reaches each tile of COVER_BIN_NODES × COVER_BIN_NODES cover nodes.
@group(0) @binding(9) var<storage, read> cover_bins: array<u32>;
const COVER_BIN_NODES: u32 = 8u;
// The live plants (indices into `plants`) whose footprint box meets a narrowed re-bake's
// footprint box (footprints_box).
@group(0) @binding(10) var<storage, read> foot_list: array<u32>;
// Per cell: Σ −ln(factor) × 2³², lo and hi words.
@group(0) @binding(3) var<storage, read_write> log_sum: array<atomic<u32>>;
// Per node: (Σ w b h lo, hi) × 2³², and the sum as f32 bits (what the finish reads: one word
// a node instead of two and a 64-bit conversion, ~2 ms of a one-plant re-bake on lavapipe).
@group(0) @binding(4) var<storage, read_write> cover: array<vec4<u32>>;
// Per cell: (0xFFFFFFFF − lowest plant index claiming it, or 0), flags.
@group(0) @binding(5) var<storage, read_write> foot: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read_write> cells: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> plant_of_cell: array<i32>;

const WG: u32 = 64u;
const UNITS: f32 = 4294967296.0;
// aeolian_model::vegetation's constants; wind_bake.rs's test `shader_constants_match_the_model`
// checks each against the model.
const WAKE_BETA: f32 = 0.18;
const LEE_RECOVERY_HEIGHTS: f32 = 4.8;
const MAX_LOG_TERM: f32 = 40.0;
const COVER_LAMBDA_MIN: f32 = 0.005;
const COVER_LAMBDA_MAX: f32 = 0.1;
const CELL_TRUNK: u32 = 1u;
const TRUNK_NEAR_RADII: f32 = 4.0;
const TRUNK_NEAR_FULL_RADII: f32 = 2.5;
const MAX_WIND_FACTOR: f32 = 2.0;

// v ≥ 0 in fixed point (× 2³², rounded) as (lo, hi).
fn to_fixed(v: f32) -> vec2<u32> {
    let t = round(v * UNITS);
    let hi = floor(t / UNITS);
    return vec2<u32>(u32(t - hi * UNITS), u32(hi));
}

fn negate64(a: vec2<u32>) -> vec2<u32> {
    let lo = ~a.x + 1u;
    return vec2<u32>(lo, ~a.y + select(0u, 1u, lo == 0u));
}

fn signed_fixed(v: f32, sign: i32) -> vec2<u32> {
    let t = to_fixed(v);
    return select(t, negate64(t), sign < 0);
}

fn add64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let lo = a.x + b.x;
    return vec2<u32>(lo, a.y + b.y + select(0u, 1u, lo < a.x));
}

fn fixed_to_f32(a: vec2<u32>) -> f32 {
    return f32(bitcast<i32>(a.y)) + f32(a.x) / UNITS;
}

// Rust's f64::round (half away from zero), for the minimal image.
fn round_away(x: f32) -> f32 {
    return sign(x) * floor(abs(x) + 0.5);
}

// An unwrapped cell index of a box (within one field length of the field) wrapped into
// [0, n): selects, not a modulo (integer division is slow on GPUs and scalar on lavapipe).
fn wrap(r: i32, n: u32) -> u32 {
    let m = i32(n);
    return u32(r + select(0, m, r < 0) - select(0, m, r >= m));
}

// (along, across, distance) of cell (gx, gy)'s centre from a plant, in metres.
fn offset(p: Plant, gx: u32, gy: u32) -> vec3<f32> {
    var u = f32(i32(gx) - p.cell.x) + 0.5 - p.frac.x;
    var v = f32(i32(gy) - p.cell.y) + 0.5 - p.frac.y;
    if (grid.open == 0u) {
        u = u - round_away(u / f32(grid.width)) * f32(grid.width);
        v = v - round_away(v / f32(grid.height)) * f32(grid.height);
    }
    let ddx = u * grid.dx;
    let ddy = v * grid.dx;
    return vec3<f32>(ddx * grid.wx + ddy * grid.wy, -ddx * grid.wy + ddy * grid.wx, sqrt(ddx * ddx + ddy * ddy));
}

// vegetation::wake_deficit: Okin's lee recovery on the centre line from the plant's near-lee
// deficit (p.near_lee), Schlichting's profile across, faded out over the last fifth of the wake.
fn wake_deficit(p: Plant, x: f32, y: f32) -> f32 {
    if (!(x > 0.0) || p.cd <= 0.0 || p.breadth <= 0.0 || !(p.height > 0.0) || x >= p.length) {
        return 0.0;
    }
    let cdd = p.cd * p.breadth;
    let b = sqrt(10.0) * WAKE_BETA * sqrt(x * cdd);
    let eta = abs(y) / b;
    if (eta >= 1.0) {
        return 0.0;
    }
    let s = 1.0 - eta * sqrt(eta);
    let t = clamp((x / p.length - 0.8) / 0.2, 0.0, 1.0);
    let fade = 1.0 - t * t * (3.0 - 2.0 * t);
    return p.near_lee * s * s * exp(-x / (LEE_RECOVERY_HEIGHTS * p.height)) * fade;
}

// The plant's −ln(factor) term at the unwrapped cell (ux, uy) of its wake box (bake.rs
// `Grid::splat`): its canopy inside the disc (trunks: none, their factor is 0 from the
// footprint; periodic: once, at the image within half a field), its wake outside; 0 where it
// has no effect. The offset is from the plant itself, not its minimal image, so a wake longer
// than a periodic field wraps onto the cells downwind of the plant's images.
fn wake_term(p: Plant, ux: i32, uy: i32) -> f32 {
    let u = f32(ux - p.cell.x) + 0.5 - p.frac.x;
    let v = f32(uy - p.cell.y) + 0.5 - p.frac.y;
    let ddx = u * grid.dx;
    let ddy = v * grid.dx;
    let along = ddx * grid.wx + ddy * grid.wy;
    let across = -ddx * grid.wy + ddy * grid.wx;
    let dist = sqrt(ddx * ddx + ddy * ddy);
    if (dist <= p.radius) {
        let hw = 0.5 * f32(grid.width);
        let hh = 0.5 * f32(grid.height);
        let own_image = grid.open == 1u || (u >= -hw && u < hw && v >= -hh && v < hh);
        return select(0.0, p.canopy_log, p.trunk == 0u && own_image);
    }
    // A trunk's near field speeds the wind up beside it (a negative term).
    var term = 0.0;
    if (p.trunk == 1u) {
        term = trunk_near_field_log(dist, along, across, p.radius);
    }
    if (along > 0.0 && along < p.length && abs(across) < p.b_end) {
        let d = wake_deficit(p, along, across);
        if (d > 0.0) {
            term += min(-log(1.0 - d), MAX_LOG_TERM);
        }
    }
    return term;
}

// vegetation::trunk_near_field_log: −ln of potential flow's speed-up beside a trunk where it
// speeds the wind up, tapered out between TRUNK_NEAR_FULL_RADII and TRUNK_NEAR_RADII radii.
fn trunk_near_field_log(r: f32, along: f32, across: f32, radius: f32) -> f32 {
    if (!(radius > 0.0) || !(r > radius) || r >= TRUNK_NEAR_RADII * radius) {
        return 0.0;
    }
    let a = (radius / r) * (radius / r);
    let cos_2theta = (along * along - across * across) / (r * r);
    let u2 = 1.0 - 2.0 * a * cos_2theta + a * a;
    if (!(u2 > 1.0)) {
        return 0.0;
    }
    let t = clamp((r / radius - TRUNK_NEAR_FULL_RADII) / (TRUNK_NEAR_RADII - TRUNK_NEAR_FULL_RADII), 0.0, 1.0);
    return -0.5 * log(u2) * (1.0 - t * t * (3.0 - 2.0 * t));
}

// Any unwrapped index wrapped into [0, n) (a periodic wake box may span several fields).
fn wrap_any(r: i32, n: u32) -> u32 {
    let m = i32(n);
    let q = r % m;
    return u32(q + select(0, m, q < 0));
}

// bake.rs `wake_cone_span`: the t interval (t: a row's cell offset in x from the plant, m)
// where 0 < along < length and across² < k2 along; empty (x ≥ y) where the row misses the cone.
const FLAT: f32 = 1e-9;
const FAR: f32 = 1e30;
fn wake_cone_span(a0: f32, b0: f32, length: f32, k2: f32) -> vec2<f32> {
    let none = vec2<f32>(FAR, -FAR);
    var lo = -FAR;
    var hi = FAR;
    if (abs(grid.wx) > FLAT) {
        let t0 = -a0 / grid.wx;
        let t1 = (length - a0) / grid.wx;
        lo = min(t0, t1);
        hi = max(t0, t1);
    } else if (!(a0 > 0.0 && a0 < length)) {
        return none;
    }
    let a = grid.wy * grid.wy;
    let b = -(2.0 * b0 * grid.wy + k2 * grid.wx);
    let c = b0 * b0 - k2 * a0;
    if (a > FLAT) {
        let disc = b * b - 4.0 * a * c;
        if (disc <= 0.0) {
            return none;
        }
        let q = -0.5 * (b + select(-1.0, 1.0, b >= 0.0) * sqrt(disc));
        let r0 = q / a;
        let r1 = c / q;
        lo = max(lo, min(r0, r1));
        hi = min(hi, max(r0, r1));
    } else if (abs(b) > FLAT) {
        let root = -c / b;
        if (b > 0.0) {
            hi = min(hi, root);
        } else {
            lo = max(lo, root);
        }
    } else if (c >= 0.0) {
        return none;
    }
    return select(none, vec2<f32>(lo, hi), lo < hi);
}

// bake.rs `Grid::row_span`: the columns [x, y) of the box (0 ≤ x ≤ y ≤ nx) of unwrapped row
// uy that can hold a term — the canopy disc and the wake's cone, padded by a cell (the
// per-cell test stays, so a span a cell wider than the CPU's changes nothing).
fn row_span(p: Plant, uy: i32, nx: u32) -> vec2<u32> {
    let ddy = (f32(uy - p.cell.y) + 0.5 - p.frac.y) * grid.dx;
    var lo = FAR;
    var hi = -FAR;
    // The canopy disc, or the disc of a trunk's near field.
    let disc = select(p.radius, TRUNK_NEAR_RADII * p.radius, p.trunk == 1u);
    if (abs(ddy) <= disc) {
        let half = sqrt(disc * disc - ddy * ddy);
        lo = -half;
        hi = half;
    }
    // b(along)² = b_end² along / length (Schlichting's √along spread).
    let cone = wake_cone_span(ddy * grid.wy, ddy * grid.wx, p.length, p.b_end * p.b_end / p.length);
    if (cone.x < cone.y) {
        lo = min(lo, cone.x);
        hi = max(hi, cone.y);
    }
    if (!(lo <= hi)) {
        return vec2<u32>(0u, 0u);
    }
    // The cell centre at t: column t / dx − 0.5 + frac.x + cell.x of the field, less the box's first.
    let base = f32(p.cell.x - p.wake_box.x) + p.frac.x - 0.5;
    let a = clamp(floor(lo / grid.dx + base) - 1.0, 0.0, f32(nx));
    let b = clamp(ceil(hi / grid.dx + base) + 2.0, 0.0, f32(nx));
    return vec2<u32>(u32(a), u32(max(a, b)));
}

// The wakes: one workgroup per plant (x + 65 535 y), ROW_LANES lanes a row striding over the
// columns of its span (`row_span`). The plant is loaded once per lane, not once per cell (on
// lavapipe a struct load costs more than a cell's arithmetic).
fn plant_of_group(wg: vec3<u32>) -> u32 {
    return wg.x + 65535u * wg.y;
}

// Lanes per row: the workgroup's 64 lanes take 32 rows at a time, 2 lanes each, each lane
// working out its rows' spans itself. With all 64 lanes on one row, every lane computed every
// row's span, and lavapipe (which runs a workgroup as SIMD batches of 8 lanes, 256-bit) left
// most batches idle on the short spans of an oblique wind's rows: 2 lanes a row made the
// splat 2-3x faster along an axis and ~6x at 45° (docs/benchmarks.md, 8, 4 and 1 lanes too).
const ROW_LANES: u32 = 2u;

@compute @workgroup_size(64)
fn splat_wakes(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let e = plant_of_group(wg);
    if (e >= grid.entries) {
        return;
    }
    let p = entries[e];
    let nx = u32(p.wake_box.z);
    let ny = u32(p.wake_box.w);
    let col = lane % ROW_LANES;
    for (var ry = lane / ROW_LANES; ry < ny; ry += WG / ROW_LANES) {
        let uy = p.wake_box.y + i32(ry);
        let gy = wrap_any(uy, grid.height);
        let span = row_span(p, uy, nx);
        // The column's wrapped index steps with rx (no division per cell: scalar on lavapipe).
        var gx = wrap_any(p.wake_box.x + i32(span.x + col), grid.width);
        for (var rx = span.x + col; rx < span.y; rx += ROW_LANES) {
            let term = wake_term(p, p.wake_box.x + i32(rx), uy);
            if (term != 0.0) {
                // A near field's speed-up is a negative term.
                let v = signed_fixed(abs(term), select(p.sign, -p.sign, term < 0.0));
                let i = gy * grid.width + gx;
                let old = atomicAdd(&log_sum[2u * i], v.x);
                // The hi word changes only for a term ≥ 1, a removal or a carry: most terms
                // of a full bake need one atomic, not two (the sum is the same).
                let hi = v.y + select(0u, 1u, old + v.x < old);
                if (hi != 0u) {
                    atomicAdd(&log_sum[2u * i + 1u], hi);
                }
            }
            gx += ROW_LANES;
            while (gx >= grid.width) {
                gx -= grid.width;
            }
        }
    }
}

fn image(d: f32, len: f32) -> f32 {
    return select(d - round_away(d / len) * len, d, grid.open == 1u);
}

@compute @workgroup_size(64)
fn cover_nodes(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * WG;
    if (j >= grid.node_mx * grid.node_my) {
        return;
    }
    let ix = j % grid.node_mx;
    let iy = j / grid.node_mx;
    let x = f32(ix) * grid.node_sx;
    let y = f32(iy) * grid.node_sy;
    // The node's tile's entries (the others' terms here are 0).
    let tiles_x = cover_bins[0];
    let tiles = tiles_x * ((grid.node_my + COVER_BIN_NODES - 1u) / COVER_BIN_NODES);
    let t = (iy / COVER_BIN_NODES) * tiles_x + ix / COVER_BIN_NODES;
    let first = cover_bins[1u + t];
    let last = cover_bins[2u + t];
    let lx = f32(grid.width) * grid.dx;
    let ly = f32(grid.height) * grid.dx;
    // bake.rs `CoverNodes::term`: on a periodic field every image of a plant within the
    // window counts (a window wider than half the field holds more than the nearest one):
    // the images k whose offset b + k L on an axis is inside (−window, window).
    let periodic = grid.open == 0u;
    var front = cover[j].xy;
    for (var k = first; k < last; k++) {
        let c = entry_cover[cover_bins[2u + tiles + k]];
        let bx = image(x - c.x, lx);
        let by = image(y - c.y, ly);
        let kx = select(vec2<i32>(0, 0), vec2<i32>(i32(ceil((-grid.window - bx) / lx)), i32(floor((grid.window - bx) / lx))), periodic);
        let ky = select(vec2<i32>(0, 0), vec2<i32>(i32(ceil((-grid.window - by) / ly)), i32(floor((grid.window - by) / ly))), periodic);
        var wsum = 0.0;
        for (var l = ky.x; l <= ky.y; l++) {
            let oy = by + f32(l) * ly;
            for (var k = kx.x; k <= kx.y; k++) {
                let ox = bx + f32(k) * lx;
                let d2 = (ox * ox + oy * oy) / (grid.window * grid.window);
                if (d2 < 1.0) {
                    wsum += (1.0 - d2) * (1.0 - d2);
                }
            }
        }
        if (wsum <= 0.0) {
            continue;
        }
        let sign = select(1, -1, c.z < 0.0);
        front = add64(front, signed_fixed(wsum * abs(c.z), sign));
    }
    cover[j] = vec4<u32>(front, bitcast<u32>(fixed_to_f32(front)), 0u);
}

// One thread per plant, looping over its small box: a workgroup per plant cost ~11 µs each
// on lavapipe (11 of 1 000 plants' 19 ms one-plant re-bake), most lanes idle. (Walking only
// the disc's columns of each row, ~45 % of the box, measured no gain: 2026-12-24.)
@compute @workgroup_size(64)
fn footprints(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = gid.x + gid.y * nwg.x * WG;
    if (e >= grid.plants) {
        return;
    }
    let p = plants[e];
    let nx = u32(p.foot_box.z);
    let ny = u32(p.foot_box.w);
    for (var ry = 0u; ry < ny; ry++) {
        let gy = wrap(p.foot_box.y + i32(ry), grid.height);
        for (var rx = 0u; rx < nx; rx++) {
            let gx = wrap(p.foot_box.x + i32(rx), grid.width);
            let c = foot_claim(p, gx, gy);
            let i = gy * grid.width + gx;
            if (c.y != 0u) {
                atomicOr(&foot[2u * i + 1u], c.y);
            }
            if (c.x != 0u) {
                atomicMax(&foot[2u * i], c.x);
            }
        }
    }
}

// Plant p's claim on cell (gx, gy), as footprints and footprints_box both take it: the owner
// word 0xFFFFFFFF − index where the cell is within the plant's reach (its radius and ¾ of a
// cell; the highest word is the lowest index), and CELL_TRUNK inside a trunk; 0 where none.
fn foot_claim(p: Plant, gx: u32, gy: u32) -> vec2<u32> {
    let dist = offset(p, gx, gy).z;
    let owner = select(0u, 0xFFFFFFFFu - p.index, dist <= p.radius + 0.75 * grid.dx);
    return vec2<u32>(owner, select(0u, CELL_TRUNK, dist <= p.radius && p.trunk == 1u));
}

// A narrowed re-bake's footprints: one thread per cell of the footprint box (the changed
// plants' old and new footprint boxes), each taking the claims of the plants that can reach
// the box (foot_list) — the lowest index and the trunk flag, as footprints' atomics leave
// them after a clear — and storing them; the cells outside the box keep the last bake's.
// Instead of clearing every cell and running every plant (0.9 of a 3.7 ms one-plant re-bake
// of 1 000 plants on lavapipe).
@compute @workgroup_size(64)
fn footprints_box(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= grid.foot_w || gid.y >= grid.foot_h) {
        return;
    }
    let cx = wrap(grid.foot_x0 + i32(gid.x), grid.width);
    let cy = wrap(grid.foot_y0 + i32(gid.y), grid.height);
    var owner = 0u;
    var flags = 0u;
    for (var j = 0u; j < grid.foot_plants; j++) {
        let c = foot_claim(plants[foot_list[j]], cx, cy);
        owner = max(owner, c.x);
        flags |= c.y;
    }
    let i = cy * grid.width + cx;
    atomicStore(&foot[2u * i], owner);
    atomicStore(&foot[2u * i + 1u], flags);
}

fn smooth01(t: f32) -> f32 {
    let c = clamp(t, 0.0, 1.0);
    return c * c * (3.0 - 2.0 * c);
}

// vegetation::cover_weight.
fn cover_weight(lambda: f32) -> f32 {
    return smooth01((lambda - COVER_LAMBDA_MIN) / COVER_LAMBDA_MIN);
}

// vegetation::threshold_multiplier (Raupach, Gillette & Leys 1993; m = 0.5, σ = 1, β = 90).
const RAUPACH_M_SIGMA: f32 = 0.5;
const RAUPACH_M_BETA: f32 = 45.0;
fn threshold_multiplier(lambda: f32) -> f32 {
    return sqrt(max(1.0 - RAUPACH_M_SIGMA * lambda, 1e-3) * (1.0 + RAUPACH_M_BETA * lambda));
}

// vegetation::LaunchRatioTable::at: open sand's launch rate at the local shear u over the
// open field's, linear between the table's nodes (tapered for Bagnold's law without
// feedback); u > u*t here.
fn table_ratio(j: u32) -> f32 {
    return grid.launch_ratio[j / 4u][j % 4u];
}
fn launch_ratio(u: f32) -> f32 {
    let last = f32(grid.ratio_nodes - 1u);
    let f = min((u - grid.u_t) / grid.ratio_du, last);
    let i = min(u32(floor(f)), grid.ratio_nodes - 2u);
    let t = f - f32(i);
    let a = table_ratio(i);
    var r = a + t * (table_ratio(i + 1u) - a);
    if (grid.ratio_taper == 1u) {
        // vegetation::threshold_taper (Bagnold's law without feedback).
        let us = grid.u_star;
        let ut = grid.u_t;
        r = min(r * (1.0 - (ut / u) * (ut / u)) / (1.0 - (ut / us) * (ut / us)), 1.0);
    }
    return r;
}

fn node_value(j: u32) -> f32 {
    return bitcast<f32>(cover[j].z);
}

// One thread per cell of the finish box, x along a row and y the row (no integer division:
// slow on GPUs and scalar on lavapipe; the box starts inside the field and is at most a field
// wide, so one select wraps it).
@compute @workgroup_size(64)
fn finish(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= grid.finish_w || gid.y >= grid.height) {
        return;
    }
    let cx = wrap(grid.finish_x0 + i32(gid.x), grid.width);
    let cy = wrap(grid.finish_y0 + i32(gid.y), grid.height);
    let i = cy * grid.width + cx;
    let owner = atomicLoad(&foot[2u * i]);
    let flags = atomicLoad(&foot[2u * i + 1u]);
    let trunk = (flags & CELL_TRUNK) != 0u;
    let ls = fixed_to_f32(vec2<u32>(atomicLoad(&log_sum[2u * i]), atomicLoad(&log_sum[2u * i + 1u])));
    let wake_factor = select(min(exp(-ls), MAX_WIND_FACTOR), 0.0, trunk);
    // The cover sums, bilinear between the nodes (periodic: wrapping; open: clamped).
    let mx = grid.node_mx;
    let my = grid.node_my;
    let fy = (f32(cy) + 0.5) * grid.dx / grid.node_sy;
    let fx = (f32(cx) + 0.5) * grid.dx / grid.node_sx;
    let iy = u32(floor(fy));
    let ix = u32(floor(fx));
    let ty = fy - floor(fy);
    let tx = fx - floor(fx);
    // Periodic: the cell centres lie below the last node + one spacing, so ix < mx.
    var y0 = min(iy, my - 1u);
    var y1 = select(y0 + 1u, 0u, y0 + 1u >= my);
    var x0 = min(ix, mx - 1u);
    var x1 = select(x0 + 1u, 0u, x0 + 1u >= mx);
    if (grid.open == 1u) {
        y0 = min(iy, my - 1u);
        y1 = min(iy + 1u, my - 1u);
        x0 = min(ix, mx - 1u);
        x1 = min(ix + 1u, mx - 1u);
    }
    let f = (1.0 - tx) * (1.0 - ty) * node_value(y0 * mx + x0) + tx * (1.0 - ty) * node_value(y0 * mx + x1)
        + (1.0 - tx) * ty * node_value(y1 * mx + x0) + tx * ty * node_value(y1 * mx + x1);
    let lambda = f / grid.window_area;
    // vegetation::cover_wind_factor: the cover leaves the sand R_t² of the stress, so the
    // near-bed wind is R_t of the wake's (Raupach, Gillette & Leys 1993).
    let factor = wake_factor / threshold_multiplier(min(cover_weight(lambda) * lambda, COVER_LAMBDA_MAX));
    let u_loc = grid.u_star * factor;
    var ratio = 0.0;
    if (!trunk && u_loc > grid.u_t && grid.ratio_du > 0.0) {
        ratio = launch_ratio(u_loc);
    }
    // The sand's own roughness: the grains fly in the air between the plants (bake.rs).
    cells[i] = vec4<f32>(factor, grid.z0_bare, ratio, bitcast<f32>(flags));
    plant_of_cell[i] = select(-1, i32(0xFFFFFFFFu - owner), owner != 0u);
}
