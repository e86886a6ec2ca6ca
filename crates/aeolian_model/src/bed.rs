//! The sand bed: integer sand quanta per cell above a non-erodible bedrock.
//!
//! Heights are integers so that sand is conserved exactly and integer atomics on the GPU
//! give order-independent (deterministic) sums. One quantum is one particle's worth of sand.

use crate::params::ParamError;
use crate::kernel::MAX_COLUMN_QUANTA;

/// Bedrock and sand per cell, row-major (index = y × width + x), in quanta.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SandBed {
    pub width: u32,
    pub height: u32,
    /// Bedrock elevation, quanta (never eroded).
    pub bedrock_q: Vec<i32>,
    /// Sand above the bedrock, quanta (≥ 0).
    pub sand_q: Vec<i32>,
}

impl SandBed {
    /// A bed of `sand` quanta everywhere on flat bedrock at 0.
    pub fn uniform(width: u32, height: u32, sand: i32) -> Self {
        let n = width as usize * height as usize;
        Self { width, height, bedrock_q: vec![0; n], sand_q: vec![sand; n] }
    }

    pub fn cell_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Surface elevation of cell `i`, quanta.
    #[inline]
    pub fn surface_q(&self, i: usize) -> i32 {
        self.bedrock_q[i] + self.sand_q[i]
    }

    /// Total sand in the bed, quanta.
    pub fn total_sand(&self) -> u64 {
        self.sand_q.iter().map(|&s| s as i64).sum::<i64>() as u64
    }

    /// Checks sizes and ranges: every column non-negative and small enough for the integer maths.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), ParamError> {
        let n = width as usize * height as usize;
        if self.width != width || self.height != height || self.sand_q.len() != n || self.bedrock_q.len() != n {
            return Err(ParamError {
                field: "terrain".into(),
                message: format!("bed is {}×{} ({} cells) but the grid is {width}×{height}", self.width, self.height, self.sand_q.len()),
            });
        }
        for i in 0..n {
            let (b, s) = (self.bedrock_q[i] as i64, self.sand_q[i] as i64);
            if s < 0 || b < 0 || b + s > MAX_COLUMN_QUANTA {
                return Err(ParamError {
                    field: "terrain".into(),
                    message: format!("cell {i}: bedrock {b} and sand {s} quanta must be ≥ 0 with a sum ≤ {MAX_COLUMN_QUANTA}"),
                });
            }
        }
        Ok(())
    }

    /// Steepest slope between any cell and its N8 neighbours (periodic), degrees.
    pub fn max_slope_deg(&self, cell_size_m: f64, quantum_m: f64) -> f64 {
        let (w, h) = (self.width as i64, self.height as i64);
        let mut best = 0.0f64;
        for y in 0..h {
            for x in 0..w {
                let hi = self.surface_q((y * w + x) as usize) as f64;
                for (dx, dy) in [(1i64, 0i64), (0, 1), (1, 1), (1, -1)] {
                    let j = (((y + dy).rem_euclid(h)) * w + (x + dx).rem_euclid(w)) as usize;
                    let dist = cell_size_m * ((dx * dx + dy * dy) as f64).sqrt();
                    let s = ((hi - self.surface_q(j) as f64).abs() * quantum_m / dist).atan().to_degrees();
                    best = best.max(s);
                }
            }
        }
        best
    }

    /// Surface elevations in metres.
    pub fn surface_m(&self, quantum_m: f64) -> Vec<f32> {
        (0..self.cell_count()).map(|i| (self.surface_q(i) as f64 * quantum_m) as f32).collect()
    }
}
