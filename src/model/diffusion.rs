//! LiDiff's diffusion: a linear beta schedule, local noise offsets `x_t = x0 + σ_t ε` and the
//! regularised ε-prediction loss.

use burn::tensor::Tensor;

use super::config::ModelConfig;

/// Cumulative products of the linear schedule, `ᾱ_t = Π_{s≤t} (1 − β_s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
}

impl NoiseSchedule {
    /// `steps` betas evenly spaced from `beta_start` to `beta_end` (inclusive).
    pub fn linear(beta_start: f64, beta_end: f64, steps: usize) -> Self {
        let betas: Vec<f64> = (0..steps)
            .map(|i| {
                let f = if steps > 1 {
                    i as f64 / (steps - 1) as f64
                } else {
                    0.0
                };
                beta_start + f * (beta_end - beta_start)
            })
            .collect();
        let mut product = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                product *= 1.0 - b;
                product
            })
            .collect();
        Self {
            betas,
            alphas_cumprod,
        }
    }

    pub fn from_config(config: &ModelConfig) -> Self {
        Self::linear(config.beta_start, config.beta_end, config.diffusion_steps)
    }

    pub fn steps(&self) -> usize {
        self.betas.len()
    }

    /// `√ᾱ_t`: the signal scale of the variance-preserving process the sampler assumes.
    pub fn alpha(&self, timestep: usize) -> f64 {
        self.alphas_cumprod[timestep].sqrt()
    }

    /// `√(1 − ᾱ_t)`: the noise scale of `x_t = x0 + σ_t ε`.
    pub fn sigma(&self, timestep: usize) -> f64 {
        (1.0 - self.alphas_cumprod[timestep]).sqrt()
    }

    /// Log signal-to-noise ratio `λ_t = ln(α_t / σ_t)`.
    pub fn lambda(&self, timestep: usize) -> f64 {
        (self.alpha(timestep) / self.sigma(timestep)).ln()
    }
}

/// LiDiff's loss: `MSE(ε̂, ε) + w · [(mean ε̂)² + (std ε̂ − 1)²]`, over all elements, with the
/// unbiased standard deviation as `torch.std` computes it. Returns a `[1]` tensor.
pub fn denoising_loss(
    predicted: Tensor<2>,
    noise: Tensor<2>,
    regularization_weight: f64,
) -> Tensor<1> {
    let [n, d] = predicted.dims();
    let count = (n * d) as f64;
    let flat = predicted.clone().reshape([n * d]);
    let mse = (predicted - noise).square().mean();
    let mean = flat.clone().mean();
    let centred = flat - mean.clone();
    let var = centred.square().sum() / (count - 1.0).max(1.0);
    let std = var.sqrt();
    mse + (mean.square() + (std - 1.0).square()) * regularization_weight
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn schedule_values_follow_the_formulas() {
        let s = NoiseSchedule::linear(3.5e-5, 0.007, 1000);
        assert_eq!(s.steps(), 1000);
        assert!((s.betas[0] - 3.5e-5).abs() < 1e-15);
        assert!((s.betas[999] - 0.007).abs() < 1e-15);
        assert!((s.betas[500] - (3.5e-5 + 500.0 / 999.0 * (0.007 - 3.5e-5))).abs() < 1e-15);
        assert!((s.alphas_cumprod[0] - (1.0 - 3.5e-5)).abs() < 1e-15);
        let direct: f64 = s.betas.iter().map(|b| (1.0 - b).ln()).sum::<f64>().exp();
        assert!((s.alphas_cumprod[999] - direct).abs() < 1e-12);
        // ᾱ_T ≈ exp(−Σβ) ≈ exp(−3.52): the scan's offsets are nearly pure noise at t = 999.
        assert!(
            (0.028..0.032).contains(&s.alphas_cumprod[999]),
            "{}",
            s.alphas_cumprod[999]
        );
        for t in [0, 10, 500, 999] {
            let (a, sg) = (s.alpha(t), s.sigma(t));
            assert!((a * a + sg * sg - 1.0).abs() < 1e-12);
            assert!((s.lambda(t) - (a / sg).ln()).abs() < 1e-12);
        }
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn loss_matches_a_hand_computation() {
        let device = Device::flex();
        let p = [[0.5f32, -1.0, 2.0], [1.5, 0.0, -0.5]];
        let e = [[0.0f32, -1.0, 1.0], [1.0, 1.0, 0.0]];
        let predicted = Tensor::<2>::from_data(TensorData::from(p), &device);
        let noise = Tensor::<2>::from_data(TensorData::from(e), &device);
        let loss: f32 = denoising_loss(predicted, noise, 5.0).into_scalar::<f32>();
        let flat: Vec<f64> = p.iter().flatten().map(|&v| v as f64).collect();
        let target: Vec<f64> = e.iter().flatten().map(|&v| v as f64).collect();
        let mse = flat
            .iter()
            .zip(&target)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / 6.0;
        let mean = flat.iter().sum::<f64>() / 6.0;
        let std = (flat.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 5.0).sqrt();
        let expected = mse + 5.0 * (mean * mean + (std - 1.0).powi(2));
        assert!(
            (loss as f64 - expected).abs() < 1e-5,
            "{loss} vs {expected}"
        );
    }
}
