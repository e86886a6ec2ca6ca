//! The simulation clock: how frames turn into whole steps of each field's `dt_s`.
//!
//! One [`SandClock`] paces every field (pause, time scale, steps per frame are shared, like
//! `Time<Virtual>`); each field keeps its own remainder and sand time ([`SandFieldTime`]),
//! since fields may step with different `dt_s`. `Time<Sand>` is the sand time of the first
//! running field (the lowest entity), for games with one field.

use bevy::prelude::*;

/// How the [`SandClock`] turns frames into steps.
#[derive(Clone, Copy, Debug, PartialEq, Reflect)]
pub enum SandPacing {
    /// Steps follow `Time<Virtual>` scaled by [`SandClock::time_scale`]: each field adds the
    /// frame's virtual delta and runs the whole steps of its `dt_s` that it holds, at most
    /// `max_steps_per_frame`; a backlog beyond that is dropped and counted
    /// ([`SandClock::dropped_steps`]), never run late. Pausing `Time<Virtual>` pauses the sand.
    /// The same wall time gives the same number of steps at any frame rate.
    RealTime {
        /// Most steps one field runs in one frame.
        max_steps_per_frame: u32,
    },
    /// `substeps_per_frame × time_scale` steps every frame, whatever the frame took: exact step
    /// counts for headless runs, tests and benchmarks.
    StepsPerFrame,
}

/// The simulation clock of all fields. The default follows real (virtual) time; headless
/// apps step a fixed number of steps per frame.
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource)]
pub struct SandClock {
    /// No steps run (single steps still do).
    pub paused: bool,
    /// How frames turn into steps.
    pub pacing: SandPacing,
    /// Steps per frame at `time_scale` 1 under [`SandPacing::StepsPerFrame`].
    pub substeps_per_frame: u32,
    /// Simulated seconds per virtual second (real time) or multiplier of the steps per frame.
    pub time_scale: f64,
    /// When set, stop after this many more steps (headless runs and tests). With several
    /// fields each runs at most this many; it counts down by the most any field ran.
    pub remaining_steps: Option<u64>,
    /// Under [`SandPacing::RealTime`]: adapt `max_steps_per_frame` so that frames take about
    /// this long (seconds of real time; the cap shrinks when frames run over, grows while
    /// steps are being dropped and frames are short). None: the cap stays as set.
    pub frame_budget_s: Option<f64>,
    /// Steps the real-time clock wanted but did not run (cap reached), summed over fields,
    /// since the app started.
    pub dropped_steps: u64,
    single_steps: u32,
    accumulator: f64,
}

/// Default cap on steps per frame under real-time pacing: 8 steps of 5 ms is 40 ms of sand
/// per frame, real time at 25 frames per second and more.
pub const DEFAULT_MAX_STEPS_PER_FRAME: u32 = 8;

impl Default for SandClock {
    fn default() -> Self {
        Self {
            paused: false,
            pacing: SandPacing::RealTime { max_steps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME },
            substeps_per_frame: DEFAULT_MAX_STEPS_PER_FRAME,
            time_scale: 1.0,
            remaining_steps: None,
            frame_budget_s: None,
            dropped_steps: 0,
            single_steps: 0,
            accumulator: 0.0,
        }
    }
}

impl SandClock {
    /// A clock that runs `n` steps per frame (see [`SandPacing::StepsPerFrame`]).
    pub fn steps_per_frame(n: u32) -> Self {
        Self { pacing: SandPacing::StepsPerFrame, substeps_per_frame: n, ..default() }
    }

    /// A real-time clock capped at `max_steps_per_frame`, adapting the cap to `frame_budget_s`
    /// when given (see [`Self::frame_budget_s`]).
    pub fn real_time(max_steps_per_frame: u32, frame_budget_s: Option<f64>) -> Self {
        Self { pacing: SandPacing::RealTime { max_steps_per_frame }, frame_budget_s, ..default() }
    }

    /// Runs exactly one step on the next frame, paused or not.
    pub fn single_step(&mut self) {
        self.single_steps += 1;
    }

    /// The steps per frame the clock may run now: the cap under real time, the fixed count
    /// otherwise.
    pub fn steps_cap(&self) -> u32 {
        match self.pacing {
            SandPacing::RealTime { max_steps_per_frame } => max_steps_per_frame,
            SandPacing::StepsPerFrame => self.substeps_per_frame,
        }
    }

    /// Steps for a frame whose virtual time advanced by `virtual_delta_s`, for one field with
    /// steps of `dt_s` (the clock's own remainder; the plugin keeps one per field).
    pub fn take_steps(&mut self, virtual_delta_s: f64, dt_s: f64) -> u32 {
        let single = self.begin_frame();
        let mut acc = self.accumulator;
        let n = self.steps_for(&mut acc, single, virtual_delta_s, dt_s);
        self.accumulator = acc;
        self.end_frame(n);
        n
    }

    /// Starts a frame: the single steps asked for since the last one.
    pub(crate) fn begin_frame(&mut self) -> u32 {
        std::mem::take(&mut self.single_steps)
    }

    /// Steps of one field this frame, from its remainder `acc` (see [`Self::take_steps`]).
    pub(crate) fn steps_for(&mut self, acc: &mut f64, single: u32, virtual_delta_s: f64, dt_s: f64) -> u32 {
        let mut n = single;
        if !self.paused && self.time_scale.is_finite() && self.time_scale > 0.0 {
            let want = match self.pacing {
                SandPacing::StepsPerFrame => self.substeps_per_frame as f64 * self.time_scale,
                SandPacing::RealTime { .. } if dt_s > 0.0 && virtual_delta_s.is_finite() => virtual_delta_s.max(0.0) * self.time_scale / dt_s,
                SandPacing::RealTime { .. } => 0.0,
            };
            *acc += want;
            let whole = acc.floor().min(1.0e9);
            *acc -= whole;
            let mut whole = whole as u64;
            if let SandPacing::RealTime { max_steps_per_frame } = self.pacing {
                if whole > max_steps_per_frame as u64 {
                    self.dropped_steps += whole - max_steps_per_frame as u64;
                    whole = max_steps_per_frame as u64;
                }
            }
            n = n.saturating_add(whole.min(u32::MAX as u64) as u32);
        }
        match self.remaining_steps {
            Some(rem) => (n as u64).min(rem) as u32,
            None => n,
        }
    }

    /// Ends a frame in which the busiest field ran `ran` steps.
    pub(crate) fn end_frame(&mut self, ran: u32) {
        if let Some(rem) = self.remaining_steps.as_mut() {
            *rem -= (ran as u64).min(*rem);
        }
    }

    /// Under real-time pacing with a [`Self::frame_budget_s`]: moves the cap towards the
    /// budget after a frame of `frame_s` real seconds — one step fewer (a quarter fewer for
    /// large caps) when the frame ran over, one more while steps are being dropped and the
    /// frame was under it. The cap settles where the frame time crosses the budget.
    pub fn adapt_to_frame_time(&mut self, frame_s: f64, dropping: bool) {
        let (Some(budget), SandPacing::RealTime { max_steps_per_frame }) = (self.frame_budget_s, &mut self.pacing) else { return };
        if !(frame_s.is_finite() && budget > 0.0) {
            return;
        }
        if frame_s > budget {
            *max_steps_per_frame = max_steps_per_frame.saturating_sub((*max_steps_per_frame / 4).max(1)).max(1);
        } else if dropping {
            *max_steps_per_frame = max_steps_per_frame.saturating_add(1).min(100_000);
        }
    }
}

/// Simulated sand time, as a `Time<Sand>` resource: the time of the first running field (the
/// lowest entity; see [`SandFieldTime`] for each field's own). It advances by the steps
/// recorded each frame (steps × `dt_s`), so `elapsed()` is the simulated time of that field
/// and `delta()` the sand time of the last frame. Restarts at zero when that field restarts.
#[derive(Clone, Copy, Debug, Default, Reflect)]
pub struct Sand {
    /// Steps recorded since the field started.
    pub steps: u64,
    /// Sand seconds per real second over the last ~2 s of frames (the honest speed readout).
    pub speed: f64,
}

/// One field's sand time: steps recorded since it (re)started, simulated seconds, and the
/// speed readout (sand seconds per real second over the last ~2 s).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Component)]
pub struct SandFieldTime {
    /// Steps recorded since the field started.
    pub steps: u64,
    /// Simulated seconds since the field started.
    pub elapsed_s: f64,
    /// Steps recorded this frame.
    pub steps_this_frame: u32,
    /// Sand seconds per real second over the last ~2 s of frames.
    pub speed: f64,
    accumulator: f64,
    window_sand_s: f64,
    window_real_s: f64,
}

impl SandFieldTime {
    /// Records a frame of `n` steps of `dt_s` that took `real_s` of real time.
    pub(crate) fn advance(&mut self, n: u32, dt_s: f64, real_s: f64) {
        let sand_dt = n as f64 * dt_s;
        self.steps += n as u64;
        self.steps_this_frame = n;
        self.elapsed_s += sand_dt;
        self.window_sand_s += sand_dt;
        self.window_real_s += real_s;
        if self.window_real_s >= 2.0 {
            self.speed = self.window_sand_s / self.window_real_s;
            self.window_sand_s = 0.0;
            self.window_real_s = 0.0;
        }
    }

    pub(crate) fn accumulator(&mut self) -> &mut f64 {
        &mut self.accumulator
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two fields with different steps share one clock: each keeps its own remainder, the
    /// backlog of each is dropped and counted, and `remaining_steps` bounds both.
    #[test]
    fn one_clock_paces_fields_with_different_steps() {
        let mut clock = SandClock::real_time(1000, None);
        let (mut a, mut b) = (0.0, 0.0);
        let (mut na, mut nb) = (0u32, 0u32);
        for _ in 0..144 {
            let single = clock.begin_frame();
            let x = clock.steps_for(&mut a, single, 1.0 / 144.0, 0.005);
            let y = clock.steps_for(&mut b, single, 1.0 / 144.0, 0.002);
            clock.end_frame(x.max(y));
            na += x;
            nb += y;
        }
        assert!((na as i64 - 200).abs() <= 1 && (nb as i64 - 500).abs() <= 1, "{na} {nb}");
        assert_eq!(clock.dropped_steps, 0);
        clock.remaining_steps = Some(3);
        clock.pacing = SandPacing::StepsPerFrame;
        clock.substeps_per_frame = 5;
        let single = clock.begin_frame();
        let (x, y) = (clock.steps_for(&mut a, single, 0.0, 0.005), clock.steps_for(&mut b, single, 0.0, 0.002));
        clock.end_frame(x.max(y));
        assert_eq!((x, y, clock.remaining_steps), (3, 3, Some(0)));
    }
}
