//! `distill --guided-regression`: guidance distillation (Meng et al. 2023, stage one) on the
//! [`Distiller`]'s frozen model, student and prepared examples, in place of the
//! score-distillation step.

use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Distiller, Example};
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::network::{Condition, SparseHierarchy};
use crate::model::preprocess::resample_to_count;
use crate::model::sampler::evenly_spaced_timesteps;
use crate::model::tensor_values;
use crate::model::training::{add_noise, standard_normal};

impl Distiller {
    /// `--guided-regression`: one SGD step of the student's conditional prediction towards the
    /// frozen model's guided one, `ε_u + W (ε_c − ε_u)`, at `x_t = x0 + σ_t ε` for the
    /// augmented ground truth `x0` and one of the 8 sampling timesteps (where the student
    /// runs by default; 999 is also the one-step student's). With a `guidance_interval`, W
    /// applies only at the timesteps inside it and the target elsewhere is the frozen model's
    /// conditional prediction: the student learns the frozen model's interval-guided sampling.
    /// Returns the loss and timestep.
    pub(super) fn regression_step(
        &mut self,
        example: &Example,
        lr: f64,
        iteration: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, usize)> {
        let model = &self.model;
        let timesteps = evenly_spaced_timesteps(model.diffusion_steps, 8);
        let timestep = timesteps[rng.random_range(0..timesteps.len())];
        let x0 = resample_to_count(&example.ground_truth, model.scene_points, rng);
        let noise = standard_normal(x0.len() * 3, rng);
        let x_t = add_noise(&x0, &noise, self.schedule.sigma(timestep) as f32);
        let target = self.frozen_target(&x_t, timestep, &example.condition)?;
        let predicted =
            self.student
                .denoiser
                .forward(&x_t, timestep, &example.training_condition, model)?;
        let target =
            Tensor::<2>::from_data(TensorData::new(target, [x_t.len(), 3]), &predicted.device());
        let loss = (predicted - target).square().mean();
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(Error::Model(format!(
                "guidance regression loss became {value} at iteration {iteration}"
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.student);
        self.student = self.student_optimizer.step(lr, self.student.clone(), grads);
        Ok((value, timestep))
    }

    /// The frozen model's noise prediction at `x_t`: guided with W inside the interval, the
    /// conditional one outside it (where the frozen model samples unguided, so the student
    /// keeps its prediction there, and one forward is saved).
    fn frozen_target(
        &self,
        x_t: &[Point],
        timestep: usize,
        condition: &Condition,
    ) -> Result<Vec<f32>> {
        let model = &self.model;
        let hierarchy = SparseHierarchy::new(x_t, model, &self.plain)?;
        let frozen = &self.teacher.denoiser;
        let conditional = frozen.forward_hierarchy(&hierarchy, timestep, condition, model);
        match self.config.guidance_interval {
            Some(interval) if !interval.contains(timestep) => tensor_values(conditional),
            _ => {
                let unconditional = Condition::unconditional(model, &self.plain);
                let unguided =
                    frozen.forward_hierarchy(&hierarchy, timestep, &unconditional, model);
                let w = self.config.teacher_cfg;
                tensor_values(unguided.clone() + (conditional - unguided) * w)
            }
        }
    }
}
