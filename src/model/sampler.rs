//! DPM-Solver++ (2M, and its SDE variant) over an arbitrary descending timestep list, on the
//! offsets `y = x − x_init` as LiDiff applies it. The solver state lives in one call, so
//! nothing leaks from one scan to the next (the reference code keeps it in a shared scheduler).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

use super::diffusion::NoiseSchedule;

/// Which DPM-Solver++ update to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Solver {
    /// Deterministic second-order multistep solver of the probability-flow ODE.
    DpmSolverPp2M,
    /// Second-order multistep solver of the reverse SDE (LiDiff's `sde-dpmsolver++`).
    #[default]
    DpmSolverPp2MSde,
}

/// The timesteps at which classifier-free guidance is applied, `lo ≤ t ≤ hi`; elsewhere the
/// network runs once, conditioned (w = 1). Guidance pays for a second forward per step, and
/// where it does not change the result that forward is wasted: Kynkäänniemi et al. (2024,
/// "Applying guidance in a limited interval improves sample and distribution quality") found it
/// harmful at the highest noise levels and idle at the lowest. `lo..=hi` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GuidanceInterval {
    pub lo: usize,
    pub hi: usize,
}

impl GuidanceInterval {
    /// Every timestep: guidance at each step, as LiDiff and ScoreLiDAR sample.
    pub const ALL: GuidanceInterval = GuidanceInterval {
        lo: 0,
        hi: usize::MAX,
    };

    pub fn contains(&self, timestep: usize) -> bool {
        (self.lo..=self.hi).contains(&timestep)
    }

    /// How many of `timesteps` are guided.
    pub fn guided_steps(&self, timesteps: &[usize]) -> usize {
        timesteps.iter().filter(|&&t| self.contains(t)).count()
    }
}

impl std::fmt::Display for GuidanceInterval {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if *self == Self::ALL {
            write!(f, "all")
        } else {
            write!(f, "{}..={}", self.lo, self.hi)
        }
    }
}

impl std::str::FromStr for GuidanceInterval {
    type Err = String;

    /// `LO..=HI` (timesteps, both included) or `all`.
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        if text == "all" {
            return Ok(Self::ALL);
        }
        let (lo, hi) = text.split_once("..=").ok_or_else(|| {
            format!("expected LO..=HI (timesteps, both included) or all, got {text:?}")
        })?;
        let number = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| format!("{s:?} is not a timestep (a whole number ≥ 0)"))
        };
        let (lo, hi) = (number(lo)?, number(hi)?);
        if lo > hi {
            return Err(format!(
                "the interval {lo}..={hi} is empty: LO must be at most HI"
            ));
        }
        Ok(Self { lo, hi })
    }
}

/// `count` timesteps evenly spaced from `steps − 1` down to 0 (exclusive of 0 unless count
/// covers it), rounded: `linspace(999, 0, count + 1)[..count]`, which for count 8 gives
/// 999, 874, 749, 624, 500, 375, 250, 125 and for count 1 gives 999.
pub fn evenly_spaced_timesteps(steps: usize, count: usize) -> Vec<usize> {
    let last = (steps.max(1) - 1) as f64;
    let count = count.max(1);
    (0..count)
        .map(|i| (last - i as f64 * last / count as f64).round() as usize)
        .collect()
}

/// Checks a timestep list: non-empty, strictly descending, inside the schedule.
pub fn check_timesteps(timesteps: &[usize], schedule: &NoiseSchedule) -> Result<()> {
    if timesteps.is_empty() {
        return Err(Error::invalid("sampling needs at least one timestep"));
    }
    if let Some(&t) = timesteps.iter().find(|&&t| t >= schedule.steps()) {
        return Err(Error::invalid(format!(
            "timestep {t} is outside the schedule's 0..{}",
            schedule.steps()
        )));
    }
    if timesteps.windows(2).any(|w| w[1] >= w[0]) {
        return Err(Error::invalid(format!(
            "timesteps must strictly descend, got {timesteps:?}"
        )));
    }
    Ok(())
}

/// Integrates from `y = y_start` at `timesteps[0]` down to clean data (σ = 0, after the last
/// listed timestep). `epsilon(y, timestep)` returns the noise prediction for the offsets `y`
/// (the caller adds `x_init` back before evaluating the network). The SDE variant draws its
/// noise from `seed`.
pub fn dpm_solver_pp(
    schedule: &NoiseSchedule,
    timesteps: &[usize],
    solver: Solver,
    y_start: Vec<f32>,
    seed: u64,
    mut epsilon: impl FnMut(&[f32], usize) -> Result<Vec<f32>>,
) -> Result<Vec<f32>> {
    check_timesteps(timesteps, schedule)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut y = y_start;
    // Previous data prediction and its λ, for the second-order correction.
    let mut previous: Option<(Vec<f32>, f64)> = None;
    for (i, &t) in timesteps.iter().enumerate() {
        let eps = epsilon(&y, t)?;
        if eps.len() != y.len() {
            return Err(Error::Model(format!(
                "noise prediction has {} values for {} coordinates",
                eps.len(),
                y.len()
            )));
        }
        // Training adds unscaled noise, y_t = y_0 + σ_t ε (LiDiff's local offsets): a
        // variance-exploding process in σ_t = √(1 − ᾱ_t). Solving it as variance preserving (α_t =
        // √ᾱ_t) would scale the clean offsets by α_s/α_t at every step, 1/α_999 ≈ 5.8× in all, and
        // throw points metres off the surfaces. So α ≡ 1 and λ = −ln σ here.
        let (alpha_t, sigma_t) = (1.0, schedule.sigma(t));
        let lambda_t = -sigma_t.ln();
        let data: Vec<f32> = y
            .iter()
            .zip(&eps)
            .map(|(&yv, &e)| ((yv as f64 - sigma_t * e as f64) / alpha_t) as f32)
            .collect();
        let Some(&s) = timesteps.get(i + 1) else {
            // Last step to σ = 0: both variants reduce to the data prediction (α = 1, e^{-h} = 0).
            return Ok(data);
        };
        let (alpha_s, sigma_s) = (1.0, schedule.sigma(s));
        let lambda_s = -sigma_s.ln();
        let h = lambda_s - lambda_t;
        // D = D0 + ½ D1 with D1 = (D0 − D_prev) / r, r = h_prev / h (diffusers' "midpoint").
        let correction = previous.as_ref().map(|(prev, lambda_prev)| {
            let r = (lambda_t - lambda_prev) / h;
            (prev, 0.5 / r)
        });
        let combined = |j: usize| -> f64 {
            let d0 = data[j] as f64;
            match correction {
                Some((prev, half_over_r)) => d0 + half_over_r * (d0 - prev[j] as f64),
                None => d0,
            }
        };
        match solver {
            Solver::DpmSolverPp2M => {
                let a = sigma_s / sigma_t;
                let b = -alpha_s * ((-h).exp() - 1.0);
                for (j, yv) in y.iter_mut().enumerate() {
                    *yv = (a * *yv as f64 + b * combined(j)) as f32;
                }
            }
            Solver::DpmSolverPp2MSde => {
                let a = sigma_s / sigma_t * (-h).exp();
                let b = alpha_s * (1.0 - (-2.0 * h).exp());
                let c = sigma_s * (1.0 - (-2.0 * h).exp()).max(0.0).sqrt();
                for (j, yv) in y.iter_mut().enumerate() {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *yv = (a * *yv as f64 + b * combined(j) + c * z) as f32;
                }
            }
        }
        previous = Some((data, lambda_t));
    }
    Err(Error::Model("sampler ended without a final step".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guidance_interval_parses_counts_and_prints_back() {
        let interval: GuidanceInterval = "125..=624".parse().unwrap();
        assert_eq!(interval, GuidanceInterval { lo: 125, hi: 624 });
        let eight = evenly_spaced_timesteps(1000, 8);
        // 999, 874, 749 above; 624, 500, 375, 250, 125 inside.
        assert_eq!(interval.guided_steps(&eight), 5);
        assert_eq!(GuidanceInterval::ALL.guided_steps(&eight), 8);
        assert_eq!(interval.guided_steps(&[999]), 0);
        assert_eq!(
            interval.to_string().parse::<GuidanceInterval>(),
            Ok(interval)
        );
        assert_eq!("all".parse::<GuidanceInterval>(), Ok(GuidanceInterval::ALL));
        assert_eq!(GuidanceInterval::ALL.to_string(), "all");
        for bad in ["624..=125", "125..624", "x..=3", "", "1..=-2"] {
            assert!(bad.parse::<GuidanceInterval>().is_err(), "{bad:?} parsed");
        }
    }

    /// Exact ε-predictor of the training process `y_t = y_0 + σ_t ε` for 1-D data N(μ, s²):
    /// `E[ε | y_t] = σ (y − μ) / (s² + σ²)`.
    fn exact_epsilon(
        schedule: &NoiseSchedule,
        mu: f64,
        s: f64,
    ) -> impl Fn(&[f32], usize) -> Result<Vec<f32>> + '_ {
        move |y, t| {
            let sg = schedule.sigma(t);
            Ok(y.iter()
                .map(|&v| (sg * (v as f64 - mu) / (s * s + sg * sg)) as f32)
                .collect())
        }
    }

    #[test]
    fn timestep_lists_match_scorelidar() {
        assert_eq!(
            evenly_spaced_timesteps(1000, 8),
            vec![999, 874, 749, 624, 500, 375, 250, 125]
        );
        assert_eq!(evenly_spaced_timesteps(1000, 4), vec![999, 749, 500, 250]);
        assert_eq!(evenly_spaced_timesteps(1000, 2), vec![999, 500]);
        assert_eq!(evenly_spaced_timesteps(1000, 1), vec![999]);
        assert_eq!(evenly_spaced_timesteps(1000, 50).len(), 50);
        let schedule = NoiseSchedule::linear(3.5e-5, 0.007, 1000);
        assert!(check_timesteps(&[999, 999], &schedule).is_err());
        assert!(check_timesteps(&[1000], &schedule).is_err());
        assert!(check_timesteps(&[], &schedule).is_err());
    }

    #[test]
    fn ode_solver_lands_on_the_exact_flow_map_of_a_gaussian() {
        // The probability-flow ODE maps y_T to μ + s (y_T − μ) / √(s² + σ_T²).
        let schedule = NoiseSchedule::linear(3.5e-5, 0.007, 1000);
        let (mu, s) = (0.7, 0.3);
        let starts: Vec<f32> = vec![-2.0, -0.5, 0.0, 0.4, 1.5];
        let sg = schedule.sigma(999);
        let exact: Vec<f64> = starts
            .iter()
            .map(|&y| mu + s * (y as f64 - mu) / (s * s + sg * sg).sqrt())
            .collect();
        let error = |count: usize| {
            let out = dpm_solver_pp(
                &schedule,
                &evenly_spaced_timesteps(1000, count),
                Solver::DpmSolverPp2M,
                starts.clone(),
                0,
                exact_epsilon(&schedule, mu, s),
            )
            .unwrap();
            out.iter()
                .zip(&exact)
                .map(|(&o, e)| (o as f64 - e).abs())
                .fold(0.0, f64::max)
        };
        let (e10, e50) = (error(10), error(50));
        assert!(e50 < 0.01, "50-step error {e50}");
        assert!(
            e50 < e10,
            "error should fall with more steps: {e10} -> {e50}"
        );
    }

    #[test]
    fn sde_solver_samples_have_the_exact_posterior_mean() {
        // Reverse-SDE samples from y_T follow q(y_0 | y_T), whose mean is
        // μ + s² (y_T − μ) / (s² + σ_T²).
        let schedule = NoiseSchedule::linear(3.5e-5, 0.007, 1000);
        let (mu, s) = (-0.4, 0.5);
        let y_t = 1.2f64;
        let sg = schedule.sigma(999);
        let posterior_mean = mu + s * s * (y_t - mu) / (s * s + sg * sg);
        let posterior_std = (s * s * sg * sg / (s * s + sg * sg)).sqrt();
        let n = 20_000;
        // Every call samples with seed 7.
        let sample = || {
            dpm_solver_pp(
                &schedule,
                &evenly_spaced_timesteps(1000, 50),
                Solver::DpmSolverPp2MSde,
                vec![y_t as f32; n],
                7,
                exact_epsilon(&schedule, mu, s),
            )
            .unwrap()
        };
        let out = sample();
        let mean = out.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let std = (out.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(
            (mean - posterior_mean).abs() < 0.02,
            "mean {mean} vs {posterior_mean}"
        );
        assert!(
            (std - posterior_std).abs() < 0.05 * posterior_std,
            "std {std} vs {posterior_std}"
        );
        // Seeded: the same seed repeats the samples exactly.
        assert_eq!(out, sample());
    }
}
