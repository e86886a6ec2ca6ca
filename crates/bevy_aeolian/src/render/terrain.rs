//! The sand terrain material: `ExtendedMaterial<StandardMaterial, SandTerrainExt>`, whose
//! vertex shader (`terrain.wgsl`) displaces a flat grid by the simulation's render field on
//! the GPU (no height copy to the CPU), in the main pass and in the prepass (shadows).
//!
//! A game can put [`SandMaterial`] on its own mesh: any mesh in the xz plane whose local x
//! and z are metres from the corner of cell (0, 0), with UVs, works; [`terrain_mesh`] builds
//! one. Bind it to a field with [`SandTerrainExt::new`]; with `follow_settings` true the
//! render plugin keeps its field image and overlay in step with [`super::SandRenderSettings`].

use bevy::asset::RenderAssetUsages;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::mesh::MeshVertexBufferLayoutRef;
use bevy::pbr::{ExtendedMaterial, MaterialExtension, MaterialExtensionKey, MaterialExtensionPipeline};
use bevy::prelude::*;
use bevy::render::render_resource::{AsBindGroup, RenderPipelineDescriptor, ShaderType, SpecializedMeshPipelineError};
use bevy::shader::ShaderRef;

/// The sand terrain material.
pub type SandMaterial = ExtendedMaterial<StandardMaterial, SandTerrainExt>;

pub(crate) const TERRAIN_SHADER: &str = "embedded://bevy_aeolian/render/terrain.wgsl";

/// What the terrain shows on top of the sand colour.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Reflect)]
pub enum SandOverlay {
    #[default]
    /// Sand colour only.
    None,
    /// Surface height as a colour ramp over `overlay_range` (m).
    Height,
    /// Wind-speed factor of the baked vegetation field (sheltered cells blue).
    WindFactor,
    /// Surface change over the last ~2 s of simulated time (`gpu::FIELD_CHANGE_TAU_S`):
    /// deposition blue, erosion red, full colour at ± `overlay_range.y` m.
    ErosionDeposition,
    /// Unlit grey = (world y − lo) / (hi − lo) over `overlay_range`: checks the displacement.
    DebugWorldHeight,
    /// Aerodynamic roughness z0 (bed or plant cover), log ramp from 1 µm to 10 cm.
    Roughness,
    /// Unlit grey = vertical optical depth of the sand in flight (`render::haze`) over
    /// `overlay_range.y`.
    AirborneDepth,
}

impl SandOverlay {
    /// Every overlay.
    pub const ALL: [SandOverlay; 7] = [SandOverlay::None, SandOverlay::Height, SandOverlay::WindFactor, SandOverlay::Roughness, SandOverlay::ErosionDeposition, SandOverlay::AirborneDepth, SandOverlay::DebugWorldHeight];

    /// The shader's overlay code.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// Name for the editor.
    pub fn name(self) -> &'static str {
        match self {
            SandOverlay::None => "none",
            SandOverlay::Height => "height",
            SandOverlay::WindFactor => "wind factor",
            SandOverlay::ErosionDeposition => "erosion/deposition",
            SandOverlay::DebugWorldHeight => "debug: world height",
            SandOverlay::Roughness => "roughness z0",
            SandOverlay::AirborneDepth => "airborne sand (optical depth)",
        }
    }

    /// The next overlay in [`Self::ALL`] order (for a toggle key).
    pub fn next(self) -> Self {
        let i = Self::ALL.iter().position(|o| *o == self).unwrap_or(0);
        Self::ALL[(i + 1) % Self::ALL.len()]
    }
}

/// The uniform of the terrain shader (`SandTerrain` in `terrain.wgsl`, same field order).
#[derive(Clone, Copy, Debug, ShaderType, Reflect)]
pub struct SandTerrainUniform {
    /// Linear RGBA albedo of sand.
    pub sand_albedo: Vec4,
    /// Linear RGBA albedo of exposed bedrock.
    pub bedrock_albedo: Vec4,
    /// Grid size in cells (the field image's size).
    pub cells: UVec2,
    /// Cell size, field metres.
    pub cell_size_m: f32,
    /// Multiplies heights (1 = true scale; ripples are a few mm high).
    pub vertical_scale: f32,
    /// [`SandOverlay::code`]; none (0) or any other selects the pipeline ([`SandTerrainKey`]).
    pub overlay: u32,
    /// Overlay opacity in [0, 1].
    pub overlay_strength: f32,
    /// Height ramp range (m, world for the debug view); for erosion/deposition `y` is the
    /// change shown at full colour.
    pub overlay_range: Vec2,
    /// Sand depth below which bedrock shows through, m.
    pub bedrock_reveal_m: f32,
    /// Relative albedo variation between cells (0 = uniform).
    pub albedo_variation: f32,
    /// 1: no shadow map and no PBR loop — the relief's horizon shadow alone, no specular
    /// (for software renderers such as lavapipe, where the PBR fragment dominates the
    /// frame). With the sky term on, both looks light the sand's diffuse alike (Oren–Nayar,
    /// sky and bounce), so the two pictures differ only by the shadow map and the specular.
    /// It selects the terrain's pipeline ([`SandTerrainKey`]); the shader does not read it
    /// (it stays in the uniform, whose layout the WGSL struct mirrors).
    pub fast_lighting: u32,
    /// 1: normals per fragment from the field (12 texel loads), for meshes coarser than the
    /// grid; 0: the vertex normals (enough when the mesh has a vertex per cell). The render
    /// plugin sets it from the mesh it builds. Used where `normal_prefilter` is 0 (the
    /// pyramid serves every pixel otherwise); selects the pipeline ([`SandTerrainKey`]).
    pub fragment_normals: u32,
    /// Linear RGB illuminance (lux) that the sky gives a horizontal surface; the sand is lit
    /// by it as a hemisphere (a facet sees the fraction (1 + n_y)/2) plus the bounce from the
    /// lit sand around, replacing the scene's flat ambient light on the sand. Zero: the
    /// scene's ambient light instead. With [`super::SandRenderSettings::sky_from_sun`] the
    /// render plugin sets it from the sun ([`clear_sky_illuminance`]).
    pub sky_illuminance: Vec4,
    /// Multiplies the relief for the normals only, on top of `vertical_scale`: millimetre
    /// ripples read under a low sun without raising the geometry (Journey's sand shading:
    /// normals exaggerated for lighting, not for silhouettes).
    pub normal_scale: f32,
    /// Oren–Nayar facet slope spread σ (rad) of the sand's diffuse term (both looks with the
    /// sky on; the fast path always); 0 = Lambert.
    /// Rough granular surfaces look flatter than Lambert and brighter towards the light.
    pub diffuse_roughness: f32,
    /// Grain diameter (m) for the glints: the render plugin sets it from the field.
    pub grain_diameter_m: f32,
    /// Scales the glints (1: the sun's reflection by quartz grain facets; 0: none).
    pub glint_strength: f32,
    /// Rms slope of the grain facets for the glints' Beckmann distribution: grains lie at
    /// all angles, so their facets spread broadly around the bed's normal.
    pub glint_facet_roughness: f32,
    /// 1: normals from the slope pyramid at the pixel's footprint (`render::shade`): where a
    /// pixel covers more than a cell, the mean slope under it, not the cells its centre hits
    /// (aliasing); nearer, its level 0 (the field's centred differences, bilinear). Selects
    /// the pipeline ([`SandTerrainKey`]).
    pub normal_prefilter: u32,
    /// Material from the simulation: relative albedo change of sand that is being buried
    /// (lighter: loose, freshly sorted grains on top) or eroded (darker), at full strength
    /// when the surface gains or loses one grain layer per `fresh_renewal_s`; 0: off. Read
    /// from the render field's recent-change channel smoothed over ≥ 4 × 4 cells (the slope
    /// pyramid), so it follows migrating ripples' lee faces. A look choice, not a measurement.
    pub fresh_lightness: f32,
    /// Time in which deposition of one grain layer makes the surface fully fresh, s.
    pub fresh_renewal_s: f32,
    /// Time scale of the recent-change channel, s: the render plugin sets it from the engine
    /// (`gpu::FIELD_CHANGE_TAU_S`), as it sets `cells` and `grain_diameter_m`.
    pub change_tau_s: f32,
    /// The saltation haze (`render::haze`): scales the optical depth of the sand in flight
    /// (1: the grains' geometric cross-section; 0: no haze). The bed seen through the layer
    /// is dimmed by e^{−τ/μ} (μ the sine of the view's elevation, ≥ 0.05), the sun reaching
    /// it likewise, and the grains' own light (Lambert spheres of the sand's albedo under the
    /// sun, the sky and the bounce) fills in what is dimmed.
    pub haze_strength: f32,
    /// Tiles of the haze image: the render plugin sets it when it binds one (0: none bound,
    /// no haze).
    pub haze_tiles: UVec2,
    /// Cells per haze tile side (set with `haze_tiles`).
    pub haze_tile_cells: u32,
}

/// Linear RGB of a clear sky's diffuse light with unit luminance: bluer than the sun
/// (rgb ∝ 0.60, 0.75, 1.0 — a look choice in the range of daylight colour temperatures above
/// 10 000 K, normalised to luminance 1).
pub const CLEAR_SKY_COLOR: Vec3 = Vec3::new(0.8152, 1.0190, 1.3587);

/// The ASHRAE clear-sky "tau" model (ASHRAE Handbook — Fundamentals 2009, ch. 14, eqs. 17–18;
/// as implemented in EnergyPlus): direct normal E_b = E₀ exp(−τ_b m^ab) and diffuse
/// horizontal E_d = E₀ exp(−τ_d m^ad), with ab and ad fitted to τ_b and τ_d and the air mass m
/// of Kasten & Young (1989). Returns E_d / E_b, the sky's horizontal illuminance per lux of
/// the sun's (normal) illuminance, at sun elevation `elevation_deg`, for τ_b = 0.40 and
/// τ_d = 2.20 (mid-range of the handbook's monthly values for a clear continental site,
/// 0.32–0.59 and 1.68–2.51): 0.150 at 12°, 0.149 at 30°, 0.161 at 60°.
pub fn clear_sky_ratio(elevation_deg: f32) -> f32 {
    let (tb, td) = (0.40f64, 2.20f64);
    let beta = (elevation_deg as f64).clamp(0.5, 90.0);
    let m = 1.0 / (beta.to_radians().sin() + 0.50572 * (6.07995 + beta).powf(-1.6364));
    let ab = 1.219 - 0.043 * tb - 0.151 * td - 0.204 * tb * td;
    let ad = 0.202 + 0.852 * tb - 0.007 * td - 0.357 * tb * td;
    (-td * m.powf(ad) + tb * m.powf(ab)).exp() as f32
}

/// The sky's horizontal illuminance (linear RGB lux, [`CLEAR_SKY_COLOR`]) under a clear sky
/// whose sun stands at `elevation_deg` with `sun_illuminance_lux` (normal to its rays, as
/// [`DirectionalLight::illuminance`]). Below the horizon: none.
pub fn clear_sky_illuminance(elevation_deg: f32, sun_illuminance_lux: f32) -> Vec4 {
    if !(elevation_deg > 0.0) || !(sun_illuminance_lux > 0.0) {
        return Vec4::ZERO;
    }
    (CLEAR_SKY_COLOR * clear_sky_ratio(elevation_deg) * sun_illuminance_lux).extend(0.0)
}

impl Default for SandTerrainUniform {
    fn default() -> Self {
        Self {
            sand_albedo: LinearRgba::from(Color::srgb(0.86, 0.72, 0.50)).to_vec4(),
            bedrock_albedo: LinearRgba::from(Color::srgb(0.45, 0.36, 0.30)).to_vec4(),
            cells: UVec2::ONE,
            cell_size_m: 0.01,
            vertical_scale: 1.0,
            overlay: 0,
            overlay_strength: 0.8,
            overlay_range: Vec2::new(0.0, 0.05),
            bedrock_reveal_m: 0.002,
            albedo_variation: 0.08,
            fast_lighting: 0,
            fragment_normals: 0,
            sky_illuminance: Vec4::ZERO,
            normal_scale: 1.0,
            diffuse_roughness: 0.5,
            grain_diameter_m: 0.15e-3,
            glint_strength: 1.0,
            glint_facet_roughness: 1.0,
            normal_prefilter: 1,
            fresh_lightness: 0.08,
            fresh_renewal_s: 60.0,
            change_tau_s: crate::gpu::FIELD_CHANGE_TAU_S as f32,
            haze_strength: 1.0,
            haze_tiles: UVec2::ZERO,
            haze_tile_cells: 1,
        }
    }
}

/// The extension part of [`SandMaterial`]: the field image and the shader's settings.
#[derive(Asset, AsBindGroup, Reflect, Debug, Clone, Default)]
#[bind_group_data(SandTerrainKey)]
pub struct SandTerrainExt {
    #[uniform(100)]
    /// The terrain look and the field's grid.
    pub params: SandTerrainUniform,
    /// `plugin::SandTextures::field` (or any image in `gpu::FIELD_FORMAT` of `params.cells`).
    #[texture(101, sample_type = "float", filterable = false)]
    pub field: Handle<Image>,
    /// Roughness length z0 per cell (R32Float, m), for the roughness overlay: the render
    /// plugin uploads it after every vegetation bake.
    #[texture(102, sample_type = "float", filterable = false)]
    pub roughness: Handle<Image>,
    /// Sun and sky visibility per cell (`render::shade::SandShade`, Rgba8Unorm: r sun, g sky;
    /// the default white image: nothing shadowed), sampled bilinearly.
    #[texture(103)]
    #[sampler(104)]
    pub shade: Handle<Image>,
    /// The slope pyramid (`render::shade::SandShade::slopes`; the default image: none, the
    /// cell-level normals everywhere), sampled trilinearly.
    #[texture(105)]
    #[sampler(106)]
    pub slopes: Handle<Image>,
    /// The saltation haze (`render::haze::SandHaze`, Rgba16Float, one texel per tile: r the
    /// vertical optical depth of the sand in flight; the default image: unused, as
    /// `params.haze_tiles` is zero), sampled bilinearly with the shade sampler.
    #[texture(107)]
    pub haze: Handle<Image>,
    /// Let the render plugin update `field`, `cells`, `cell_size_m` and the overlay settings.
    #[reflect(ignore)]
    pub follow_settings: bool,
}

/// What of [`SandTerrainExt`] selects the terrain's pipeline rather than a uniform: the
/// lighting path. A branch on a uniform costs both sides on a software renderer — lavapipe
/// runs the untaken PBR loop masked for every pixel (the demo's Demo-1 frame: ~400 ms with
/// it, ~150–190 ms without, docs/benchmarks.md "Rendering") — so the fast path is compiled
/// on its own (`SAND_FAST_LIGHTING`).
/// The same holds for the fragment's normal source and the overlays (`SAND_NORMALS_*`,
/// `SAND_OVERLAY`): without an overlay the overlay branches are not compiled; switching one
/// on builds (once) the pipeline that has them.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub struct SandTerrainKey {
    /// [`SandTerrainUniform::fast_lighting`] is on.
    pub fast_lighting: bool,
    /// Where the fragment's normal comes from.
    pub normals: TerrainNormals,
    /// [`SandTerrainUniform::overlay`] is not 0 (none).
    pub overlay: bool,
}

/// The source of the terrain fragment's shading normal, from
/// [`SandTerrainUniform::normal_prefilter`] and [`SandTerrainUniform::fragment_normals`].
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum TerrainNormals {
    /// The slope pyramid at the pixel's footprint (at or under a cell a pixel, its level 0,
    /// which holds the same centred differences as [`Self::Fragment`]): one sample.
    Pyramid,
    /// The field's centred differences around the fragment, bilinear (12 texel loads).
    Fragment,
    /// The mesh's vertex normals (a mesh with a vertex per cell).
    Vertex,
}

impl From<&SandTerrainExt> for SandTerrainKey {
    fn from(ext: &SandTerrainExt) -> Self {
        let p = &ext.params;
        let normals = if p.normal_prefilter != 0 {
            TerrainNormals::Pyramid
        } else if p.fragment_normals != 0 {
            TerrainNormals::Fragment
        } else {
            TerrainNormals::Vertex
        };
        Self { fast_lighting: p.fast_lighting != 0, normals, overlay: p.overlay != 0 }
    }
}

impl SandTerrainKey {
    /// The terrain fragment's shader defs for this key.
    pub fn fragment_defs(self) -> Vec<&'static str> {
        let mut defs = vec!["VERTEX_OUTPUT_INSTANCE_INDEX"];
        if self.fast_lighting {
            defs.push("SAND_FAST_LIGHTING");
        }
        match self.normals {
            TerrainNormals::Pyramid => defs.push("SAND_NORMALS_PYRAMID"),
            TerrainNormals::Fragment => defs.push("SAND_NORMALS_FRAGMENT"),
            TerrainNormals::Vertex => {}
        }
        if self.overlay {
            defs.push("SAND_OVERLAY");
        }
        defs
    }
}

impl SandTerrainExt {
    /// An extension bound to `field` (an image of `cells` texels, one per cell).
    pub fn new(field: Handle<Image>, cells: UVec2, cell_size_m: f32) -> Self {
        Self { params: SandTerrainUniform { cells, cell_size_m, ..default() }, field, roughness: Handle::default(), shade: Handle::default(), slopes: Handle::default(), haze: Handle::default(), follow_settings: true }
    }
}

impl MaterialExtension for SandTerrainExt {
    fn vertex_shader() -> ShaderRef {
        TERRAIN_SHADER.into()
    }
    fn fragment_shader() -> ShaderRef {
        TERRAIN_SHADER.into()
    }
    fn prepass_vertex_shader() -> ShaderRef {
        TERRAIN_SHADER.into()
    }

    /// The fragment stage needs the mesh's instance index to turn its per-fragment normal
    /// into world space, and the lighting path as a shader def ([`SandTerrainKey`]).
    fn specialize(
        _pipeline: &MaterialExtensionPipeline,
        descriptor: &mut RenderPipelineDescriptor,
        _layout: &MeshVertexBufferLayoutRef,
        key: MaterialExtensionKey<Self>,
    ) -> Result<(), SpecializedMeshPipelineError> {
        descriptor.vertex.shader_defs.push("VERTEX_OUTPUT_INSTANCE_INDEX".into());
        if let Some(f) = descriptor.fragment.as_mut() {
            f.shader_defs.extend(key.bind_group_data.fragment_defs().into_iter().map(Into::into));
        }
        Ok(())
    }
}

/// A base `StandardMaterial` that looks like dry sand: matte, slightly rough, no sheen.
pub fn sand_base_material() -> StandardMaterial {
    StandardMaterial { base_color: Color::WHITE, perceptual_roughness: 0.93, reflectance: 0.25, metallic: 0.0, ..default() }
}

/// The terrain as chunks of their own levels of detail ([`super::lod`]): `chunks` is a
/// row-major `grid` of `(cells x0, z0, x1, z1, segments)`, each a flat grid over its cells
/// (`cell_size_m` each) like [`terrain_mesh`], UVs over the whole field of `cells`. Where a
/// neighbour is coarser, the vertices of the shared edge snap along it to the neighbour's
/// (positions computed in cell units, so both sides get the same floats): the vertex shader
/// then gives both the same heights and the surface has no cracks (a few triangles by the
/// edge degenerate to lines). Returns the mesh and its quads.
pub fn terrain_mesh_chunked(cell_size_m: f32, cells: UVec2, grid: UVec2, chunks: &[(UVec4, UVec2)]) -> (Mesh, u32) {
    let size = cells.as_vec2() * cell_size_m;
    let (mut positions, mut uvs, mut indices) = (Vec::new(), Vec::new(), Vec::new());
    let mut quads = 0;
    let level = |ci: i64, cj: i64| -> Option<UVec2> {
        (ci >= 0 && cj >= 0 && (ci as u32) < grid.x && (cj as u32) < grid.y).then(|| chunks[(cj as u32 * grid.x + ci as u32) as usize].1.max(UVec2::ONE))
    };
    for (k, &(c, segments)) in chunks.iter().enumerate() {
        let (ci, cj) = ((k as u32 % grid.x) as i64, (k as u32 / grid.x) as i64);
        let (nx, nz) = (segments.x.max(1), segments.y.max(1));
        // Vertices along each edge: the coarser of this chunk's and the neighbour's.
        let left = level(ci - 1, cj).map_or(nz, |l| l.y.min(nz));
        let right = level(ci + 1, cj).map_or(nz, |l| l.y.min(nz));
        let top = level(ci, cj - 1).map_or(nx, |l| l.x.min(nx));
        let bottom = level(ci, cj + 1).map_or(nx, |l| l.x.min(nx));
        let snap = |t: u32, n: u32, m: u32| -> f32 { if m == n { t as f32 / n as f32 } else { (t as f32 / n as f32 * m as f32).round() / m as f32 } };
        let base = positions.len() as u32;
        for j in 0..=nz {
            for i in 0..=nx {
                let (mut u, mut v) = (i as f32 / nx as f32, j as f32 / nz as f32);
                if i == 0 {
                    v = snap(j, nz, left);
                } else if i == nx {
                    v = snap(j, nz, right);
                }
                if j == 0 {
                    u = snap(i, nx, top);
                } else if j == nz {
                    u = snap(i, nx, bottom);
                }
                let x = (c.x as f32 + (c.z - c.x) as f32 * u) * cell_size_m;
                let z = (c.y as f32 + (c.w - c.y) as f32 * v) * cell_size_m;
                positions.push([x, 0.0, z]);
                uvs.push([x / size.x, z / size.y]);
            }
        }
        push_grid_quads(&mut indices, base, nx, nz);
        quads += nx * nz;
    }
    (flat_mesh(positions, uvs, indices, RenderAssetUsages::RENDER_WORLD), quads)
}

/// The two triangles of each quad of an `nx × nz` grid whose `(nx + 1) × (nz + 1)` vertices
/// start at `base`, row-major, split along the (i + 1, j) – (i, j + 1) diagonal
/// (`lod::mesh_height` interpolates the same way).
fn push_grid_quads(indices: &mut Vec<u32>, base: u32, nx: u32, nz: u32) {
    for j in 0..nz {
        for i in 0..nx {
            let a = base + j * (nx + 1) + i;
            let (b, c, d) = (a + 1, a + nx + 1, a + nx + 2);
            // Counter-clockwise seen from +y.
            indices.extend_from_slice(&[a, c, b, b, c, d]);
        }
    }
}

/// A triangle list with up normals (the shader rebuilds them from the field).
fn flat_mesh(positions: Vec<[f32; 3]>, uvs: Vec<[f32; 2]>, indices: Vec<u32>, usage: RenderAssetUsages) -> Mesh {
    let normals = vec![[0.0f32, 1.0, 0.0]; positions.len()];
    Mesh::new(PrimitiveTopology::TriangleList, usage)
        .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
        .with_inserted_attribute(Mesh::ATTRIBUTE_NORMAL, normals)
        .with_inserted_attribute(Mesh::ATTRIBUTE_UV_0, uvs)
        .with_inserted_indices(Indices::U32(indices))
}

/// A flat grid in the xz plane covering `[0, size.x] × [0, size.y]` metres with
/// `(segments.x + 1) × (segments.y + 1)` vertices, up normals and UVs in [0, 1] (the shader
/// displaces it). Main-world copy kept for ray casts only if `keep_on_cpu`.
pub fn terrain_mesh(size: Vec2, segments: UVec2, keep_on_cpu: bool) -> Mesh {
    let (nx, nz) = (segments.x.max(1), segments.y.max(1));
    let mut positions = Vec::with_capacity(((nx + 1) * (nz + 1)) as usize);
    let mut uvs = Vec::with_capacity(positions.capacity());
    for j in 0..=nz {
        for i in 0..=nx {
            let (u, v) = (i as f32 / nx as f32, j as f32 / nz as f32);
            positions.push([u * size.x, 0.0, v * size.y]);
            uvs.push([u, v]);
        }
    }
    let mut indices = Vec::with_capacity((nx * nz * 6) as usize);
    push_grid_quads(&mut indices, 0, nx, nz);
    let usage = if keep_on_cpu { RenderAssetUsages::default() } else { RenderAssetUsages::RENDER_WORLD };
    flat_mesh(positions, uvs, indices, usage)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy::mesh::VertexAttributeValues;
    use std::collections::HashMap;

    /// The fast look selects its own pipeline: its key carries the setting, its shader def
    /// holds the fast lighting, and no branch on the uniform is left for lavapipe to run
    /// masked (docs/benchmarks.md, "Rendering").
    #[test]
    fn the_fast_look_is_a_pipeline_of_its_own() {
        let mut ext = SandTerrainExt::default();
        assert!(!SandTerrainKey::from(&ext).fragment_defs().contains(&"SAND_FAST_LIGHTING"));
        ext.params.fast_lighting = 1;
        assert!(SandTerrainKey::from(&ext).fragment_defs().contains(&"SAND_FAST_LIGHTING"));
        let wgsl = include_str!("terrain.wgsl");
        let fast = wgsl.find("#ifdef SAND_FAST_LIGHTING").expect("the fast lighting under its shader def");
        let (pbr, end) = (wgsl[fast..].find("#else").expect("the PBR paths after it") + fast, wgsl[fast..].find("#endif").expect("one block") + fast);
        assert!(pbr < end && wgsl[pbr..end].contains("apply_pbr_lighting"), "the PBR loop only outside the fast path");
        assert!(!wgsl[fast..pbr].contains("apply_pbr_lighting"), "no PBR loop inside the fast path");
        assert!(!wgsl.contains("terrain.fast_lighting"), "no branch on the uniform");
    }

    /// The normal's source and the overlays are pipelines too (the same reason): the
    /// default look samples the pyramid alone, and without an overlay none of the overlay
    /// branches is compiled.
    #[test]
    fn normals_and_overlays_select_pipelines() {
        let mut ext = SandTerrainExt::default();
        let defs = SandTerrainKey::from(&ext).fragment_defs();
        assert!(defs.contains(&"SAND_NORMALS_PYRAMID") && !defs.contains(&"SAND_OVERLAY"), "{defs:?}");
        ext.params.normal_prefilter = 0;
        assert_eq!(SandTerrainKey::from(&ext).normals, TerrainNormals::Vertex);
        ext.params.fragment_normals = 1;
        assert_eq!(SandTerrainKey::from(&ext).fragment_defs(), vec!["VERTEX_OUTPUT_INSTANCE_INDEX", "SAND_NORMALS_FRAGMENT"]);
        ext.params.overlay = SandOverlay::WindFactor.code();
        assert!(SandTerrainKey::from(&ext).fragment_defs().contains(&"SAND_OVERLAY"));
        let wgsl = include_str!("terrain.wgsl");
        assert!(!wgsl.contains("terrain.normal_prefilter") && !wgsl.contains("terrain.fragment_normals"), "no branch on the normal settings");
        // Every comparison of the overlay code with a particular overlay sits in a SAND_OVERLAY block.
        let mut inside = false;
        for line in wgsl.lines() {
            match line.trim() {
                "#ifdef SAND_OVERLAY" => inside = true,
                "#endif" => inside = false,
                l if l.contains("terrain.overlay == OVERLAY_") => assert!(inside, "an overlay branch outside SAND_OVERLAY: {l}"),
                _ => {}
            }
        }
    }

    /// Chunks at any mix of levels make one closed surface: apart from the field's own
    /// edges, every edge of a (non-degenerate) triangle is shared by exactly two triangles —
    /// no T-junction where a finer chunk meets a coarser one, so no crack for the displaced
    /// mesh to open. Without the edge snapping, the finer side's edges would each be used once.
    #[test]
    fn chunked_mesh_is_watertight() {
        let (cells, grid, cell) = (UVec2::new(96, 64), UVec2::new(3, 2), 0.01f32);
        for seed in 0..20u32 {
            let chunks: Vec<(UVec4, UVec2)> = (0..grid.x * grid.y)
                .map(|k| {
                    let (i, j) = (k % grid.x, k / grid.x);
                    let level = |r: u32| [1u32, 2, 3, 5, 8, 16, 32][(aeolian_model::rng::hash4(seed, k, r, 0) % 7) as usize];
                    (UVec4::new(i * 32, j * 32, (i + 1) * 32, (j + 1) * 32), UVec2::new(level(0), level(1)))
                })
                .collect();
            let (mesh, quads) = terrain_mesh_chunked(cell, cells, grid, &chunks);
            assert_eq!(quads, chunks.iter().map(|c| c.1.x * c.1.y).sum::<u32>());
            let Some(VertexAttributeValues::Float32x3(pos)) = mesh.attribute(Mesh::ATTRIBUTE_POSITION) else { panic!("positions") };
            let idx: Vec<u32> = mesh.indices().expect("indices").iter().map(|i| i as u32).collect();
            let key = |v: u32| (pos[v as usize][0].to_bits(), pos[v as usize][2].to_bits());
            let mut edges: HashMap<((u32, u32), (u32, u32)), u32> = HashMap::new();
            for t in idx.chunks_exact(3) {
                let k = [key(t[0]), key(t[1]), key(t[2])];
                if k[0] == k[1] || k[1] == k[2] || k[0] == k[2] {
                    continue; // degenerate: two vertices snapped together
                }
                for (a, b) in [(k[0], k[1]), (k[1], k[2]), (k[2], k[0])] {
                    *edges.entry(if a < b { (a, b) } else { (b, a) }).or_default() += 1;
                }
            }
            let (lx, lz) = (cells.x as f32 * cell, cells.y as f32 * cell);
            let on_border = |(x, z): (u32, u32)| {
                let (x, z) = (f32::from_bits(x), f32::from_bits(z));
                x == 0.0 || z == 0.0 || x == lx || z == lz
            };
            for ((a, b), n) in &edges {
                if on_border(*a) && on_border(*b) && (f32::from_bits(a.0) == f32::from_bits(b.0) || f32::from_bits(a.1) == f32::from_bits(b.1)) {
                    assert_eq!(*n, 1, "seed {seed}: a field-edge segment used {n} times");
                } else {
                    assert_eq!(*n, 2, "seed {seed}: edge ({}, {}) – ({}, {}) used {n} times: a crack", f32::from_bits(a.0), f32::from_bits(a.1), f32::from_bits(b.0), f32::from_bits(b.1));
                }
            }
        }
    }
}
