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
    /// The bake in flight (or done in place), until collected.
    running: Option<Job>,
}

/// A bake in flight on its worker, or done in place when no thread could be had.
enum Job {
    Worker(JoinHandle<BakeDone>),
    Done(BakeDone),
}

impl Job {
    fn is_finished(&self) -> bool {
        match self {
            Job::Worker(h) => h.is_finished(),
            Job::Done(_) => true,
        }
    }
}

/// One bake through a kept baker, timed.
fn bake(mut baker: WindBaker, params: &SandParams, live: &[PlantSpec], generation: u32) -> BakeDone {
    let t = std::time::Instant::now();
    let (field, stats) = baker.bake(params, live);
    (baker, field, stats, t.elapsed().as_secs_f64(), generation)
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
        let baker = self.baker.take().unwrap_or_default();
        let (p, l) = (params.clone(), live.clone());
        self.running = Some(match std::thread::Builder::new().name("aeolian wind bake".into()).spawn(move || bake(baker, &p, &l, generation)) {
            Ok(handle) => Job::Worker(handle),
            Err(err) => {
                // Never expected (the OS refused a thread): bake here, with a fresh baker (the
                // closure that owned the kept one is gone), so the copy still follows.
                warn!("bevy_aeolian: no worker thread for the CPU wind bake ({err}); baking it in the frame");
                Job::Done(bake(WindBaker::default(), &params, &live, generation))
            }
        });
    }

    /// Takes a finished bake's result into `veg` (blocking for it when `wait`), then starts
    /// the next request. A worker that panicked (never expected: the plants are validated)
    /// leaves the copy as it was and a fresh baker for the next bake.
    fn collect(&mut self, veg: &mut SandVegetation, wait: bool) {
        if self.running.as_ref().is_some_and(|j| wait || j.is_finished()) {
            let done = match self.running.take().expect("checked above") {
                Job::Worker(handle) => handle.join().ok(),
                Job::Done(done) => Some(done),
            };
            match done {
                Some((baker, field, stats, seconds, generation)) => {
                    self.baker = Some(baker);
                    veg.field = field.map(Arc::new);
                    veg.bake_stats = stats;
                    veg.bake_seconds = seconds;
                    veg.field_generation = generation;
                }
                None => error!("bevy_aeolian: the CPU wind bake panicked; the main world's wind field is left as it was"),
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
        if job.running.as_ref().is_some_and(Job::is_finished) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use aeolian_model::vegetation::{self, PlantKind};

    fn plant(x: f64, y: f64) -> PlantSpec {
        PlantSpec { kind: PlantKind::Porous, position_m: (x, y), height_m: 0.1, breadth_m: 0.08, porosity: 0.4, drag_coefficient: None }
    }

    /// The worker's copy is the CPU bake of the plants asked for, tagged with their
    /// generation; of two requests made while a bake runs only the latest is baked next; a
    /// kept baker re-splats only the moved plant; and an empty set gives no field.
    #[test]
    fn worker_bakes_the_latest_plants() {
        let p = SandParams { width: 64, height: 48, cell_size_m: 0.02, ..Default::default() };
        let (mut job, mut veg) = (CpuWindBake::default(), SandVegetation::default());
        let mut plants = vec![plant(0.3, 0.3), plant(0.8, 0.5), plant(1.1, 0.2)];
        job.request(&p, Arc::new(plants.clone()), 1);
        job.start();
        plants[0].position_m.0 += 0.05;
        job.request(&p, Arc::new(vec![plant(0.1, 0.1)]), 2);
        job.request(&p, Arc::new(plants.clone()), 3);
        job.collect(&mut veg, true);
        assert_eq!(veg.field_generation, 1);
        assert!(veg.field.as_deref() == vegetation::bake(&p, &[plant(0.3, 0.3), plant(0.8, 0.5), plant(1.1, 0.2)]).as_ref());
        // The next bake to land is request 3's: 2 was superseded before a worker took it.
        job.collect(&mut veg, true);
        assert_eq!(veg.field_generation, 3, "the superseded request 2 was baked");
        assert!(job.is_idle());
        assert!(veg.field.as_deref() == vegetation::bake(&p, &plants).as_ref());
        assert!(!veg.bake_stats.full && veg.bake_stats.plants_splatted == 2, "{:?}", veg.bake_stats);
        job.request(&p, Arc::new(Vec::new()), 4);
        while !job.is_idle() {
            job.collect(&mut veg, true);
        }
        assert!(veg.field.is_none() && veg.field_generation == 4);
    }
}
