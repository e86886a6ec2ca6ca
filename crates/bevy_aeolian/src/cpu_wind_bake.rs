//! The main world's copy of a field's wind field ([`SandVegetation::field`]: for
//! [`crate::query::SandQuery`], the roughness texture and the editor's overlays), baked by the
//! CPU twin ([`aeolian_model::vegetation::WindBaker`]) on a worker thread.
//!
//! The simulation does not wait for it: the render world bakes the same plants on the GPU
//! the frame they change ([`crate::gpu::GpuSandEngine::bake_vegetation`]). So dragging a plant
//! costs the main thread nothing but assigning the plants, and the copy follows a few frames
//! later (while it lags, `field_generation < generation`). One bake runs per field at a time;
//! plants that change meanwhile are baked next, the latest set only.

use crate::plugin::SandVegetation;
use aeolian_model::vegetation::{BakeStats, PlantSpec, WindBaker, WindField};
use aeolian_model::SandParams;
use bevy::prelude::*;
use std::sync::Arc;
use std::thread::JoinHandle;

/// What one worker-thread bake gives back: the baker (with its sums), the field, how the bake
/// went, its wall time (s) and the [`SandVegetation::generation`] it was asked for.
type BakeDone = (WindBaker, Option<WindField>, BakeStats, f64, u32);

/// A field's CPU bake: the request waiting for the worker, and the worker in flight.
#[derive(Component, Default)]
pub struct CpuWindBake {
    /// Settings, live plants and generation of the latest change not yet handed to a worker.
    wanted: Option<(SandParams, Arc<Vec<PlantSpec>>, u32)>,
    /// The baker between bakes (it keeps the wake sums, so a moved plant re-splats alone).
    baker: Option<WindBaker>,
    running: Option<JoinHandle<BakeDone>>,
}

impl CpuWindBake {
    /// Asks for a bake of `live` (validated) plants under `params`, replacing any request not
    /// yet started.
    pub fn request(&mut self, params: &SandParams, live: Arc<Vec<PlantSpec>>, generation: u32) {
        self.wanted = Some((params.clone(), live, generation));
    }

    /// Whether nothing is waiting or running.
    pub fn is_idle(&self) -> bool {
        self.wanted.is_none() && self.running.is_none()
    }

    fn start(&mut self) {
        if self.running.is_some() {
            return;
        }
        let Some((params, live, generation)) = self.wanted.take() else { return };
        let mut baker = self.baker.take().unwrap_or_default();
        self.running = Some(std::thread::spawn(move || {
            let t = std::time::Instant::now();
            let (field, stats) = baker.bake(&params, &live);
            (baker, field, stats, t.elapsed().as_secs_f64(), generation)
        }));
    }

    /// Takes a finished worker's result into `veg` (blocking for it when `wait`), then starts
    /// the next request. A worker that panicked (never expected: the plants are validated)
    /// leaves the copy as it was and a fresh baker for the next bake.
    fn collect(&mut self, veg: &mut SandVegetation, wait: bool) {
        if self.running.as_ref().is_some_and(|h| wait || h.is_finished()) {
            let handle = self.running.take().expect("checked above");
            match handle.join() {
                Ok((baker, field, stats, seconds, generation)) => {
                    self.baker = Some(baker);
                    veg.field = field.map(Arc::new);
                    veg.bake_stats = stats;
                    veg.bake_seconds = seconds;
                    veg.field_generation = generation;
                }
                Err(_) => error!("bevy_aeolian: the CPU wind bake panicked; the main world's wind field is left as it was"),
            }
        }
        self.start();
    }
}

/// Collects finished bakes and starts waiting ones (every frame, after the plants are
/// assigned in [`crate::plugin::SandSystems::Bake`]).
pub(crate) fn run_cpu_bakes(mut fields: Query<(&mut CpuWindBake, &mut SandVegetation)>) {
    for (mut job, mut veg) in &mut fields {
        if job.is_idle() {
            continue;
        }
        // Only a landed result touches `veg` (the roughness texture follows its changes).
        if job.running.as_ref().is_some_and(|h| h.is_finished()) {
            job.collect(&mut veg, false);
        } else {
            job.start();
        }
    }
}

/// Blocks until every field's main-world wind field is that of its current plants (tests,
/// tools and screenshots that read [`SandVegetation::field`] right after a change).
pub fn finish_cpu_bakes(world: &mut World) {
    let mut q = world.query::<(&mut CpuWindBake, &mut SandVegetation)>();
    for (mut job, mut veg) in q.iter_mut(world) {
        while !job.is_idle() {
            job.collect(&mut veg, true);
        }
    }
}
