//! Airborne grains drawn as streaks straight from the GPU particle pool (`particles.wgsl`):
//! one static mesh of `capacity` quads whose vertex shader reads the slot's position and
//! velocity from a copy of the pool made on the GPU each frame (no CPU round trip).

use bevy::asset::RenderAssetUsages;
use bevy::material::AlphaMode;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use bevy::render::render_resource::{AsBindGroup, ShaderType};
use bevy::render::storage::ShaderBuffer;
use bevy::shader::ShaderRef;

pub(crate) const PARTICLE_SHADER: &str = "embedded://bevy_aeolian/render/particles.wgsl";

/// The uniform of the streak shader (`Streaks` in `particles.wgsl`, same field order).
#[derive(Clone, Copy, Debug, ShaderType, Reflect)]
pub struct SandParticleUniform {
    /// Linear RGB albedo of a grain (lit as a Lambert sphere by the directional lights, the
    /// sky and the bounce, `grain_light.wgsl`); alpha is the streak head's opacity.
    pub color: Vec4,
    /// Grid size in cells.
    pub cells: UVec2,
    /// Cell size, field metres.
    pub cell_size_m: f32,
    /// The terrain's vertical scale (grains fly at their true height above the drawn bed).
    pub vertical_scale: f32,
    /// Streak length = speed × this (paper Fig. 4a: streaks show the grain's recent path).
    pub streak_seconds: f32,
    /// Streak width, m; 0 (the default): the field's grain diameter, so a streak is the
    /// grain's own motion-blurred image (the paper's "white lines", Fig. 4a), drawn at least
    /// a pixel wide and faded to keep its covered area.
    pub width_m: f32,
    /// Shortest streak, m.
    pub min_length_m: f32,
    /// Fraction of the pool's slots drawn, in [0, 1]: the streak mesh covers the first
    /// `density × capacity` slots (every group's lowest slots, which fill first), so vertex
    /// work shrinks with it ([`drawn_slots`]). Not read by the shader.
    pub density: f32,
    /// The sky's horizontal illuminance (linear RGB lux; zero: the scene's ambient light):
    /// the render plugin sets it as it sets the terrain's.
    pub sky_illuminance: Vec4,
}

impl SandParticleUniform {
    /// This look for a field of grains `grain_diameter_m` across: a width of zero (or one
    /// that is negative or not finite) becomes the grain diameter.
    pub fn for_grains(self, grain_diameter_m: f32) -> Self {
        let set = self.width_m.is_finite() && self.width_m > 0.0;
        Self { width_m: if set { self.width_m } else { grain_diameter_m }, ..self }
    }
}

impl Default for SandParticleUniform {
    fn default() -> Self {
        Self {
            // The sand's colour a little lighter (single grains, without the shadows between
            // the grains of a bed; the terrain's sand is sRGB 0.86, 0.72, 0.50): a look
            // choice that keeps the streaks legible over sunlit sand.
            color: LinearRgba::from(Color::srgba(0.92, 0.80, 0.60, 0.55)).to_vec4(),
            cells: UVec2::ONE,
            cell_size_m: 0.01,
            vertical_scale: 1.0,
            streak_seconds: 0.012,
            width_m: 0.0,
            min_length_m: 0.002,
            density: 1.0,
            sky_illuminance: Vec4::ZERO,
        }
    }
}

/// The streak material.
#[derive(Asset, TypePath, AsBindGroup, Debug, Clone)]
pub struct SandParticleMaterial {
    #[uniform(0)]
    /// The streak look.
    pub params: SandParticleUniform,
    /// `plugin::SandTextures::particles`.
    #[storage(1, read_only)]
    pub particles: Handle<ShaderBuffer>,
    /// `plugin::SandTextures::field` (bed height under each grain).
    #[texture(2, sample_type = "float", filterable = false)]
    pub field: Handle<Image>,
}

impl Material for SandParticleMaterial {
    fn vertex_shader() -> ShaderRef {
        PARTICLE_SHADER.into()
    }
    fn fragment_shader() -> ShaderRef {
        PARTICLE_SHADER.into()
    }
    fn alpha_mode(&self) -> AlphaMode {
        AlphaMode::Blend
    }
    fn enable_prepass() -> bool {
        false
    }
    fn enable_shadows() -> bool {
        false
    }
}

/// Slots the streak mesh covers for a pool of `capacity` at `density` (at least one).
pub fn drawn_slots(capacity: u32, density: f32) -> u32 {
    let d = if density.is_finite() { density.clamp(0.0, 1.0) } else { 1.0 };
    ((capacity as f64 * d as f64).ceil() as u32).clamp(1, capacity.max(1))
}

/// `slots` quads; vertex position = (slot, corner, 0). GPU-only.
pub fn streak_mesh(slots: u32) -> Mesh {
    let n = slots.max(1);
    let mut positions = Vec::with_capacity(n as usize * 4);
    let mut indices = Vec::with_capacity(n as usize * 6);
    for s in 0..n {
        for c in 0..4u32 {
            positions.push([s as f32, c as f32, 0.0]);
        }
        let b = s * 4;
        indices.extend_from_slice(&[b, b + 1, b + 2, b, b + 2, b + 3]);
    }
    Mesh::new(PrimitiveTopology::TriangleList, RenderAssetUsages::RENDER_WORLD)
        .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
        .with_inserted_indices(Indices::U32(indices))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streaks_default_to_the_grain_width() {
        let d = 0.2e-3;
        assert_eq!(SandParticleUniform::default().for_grains(d).width_m, d);
        for bad in [-1.0, f32::NAN, f32::INFINITY] {
            assert_eq!(SandParticleUniform { width_m: bad, ..default() }.for_grains(d).width_m, d, "width {bad}");
        }
        assert_eq!(SandParticleUniform { width_m: 0.0015, ..default() }.for_grains(d).width_m, 0.0015);
    }
}
