//! Adam (Kingma & Ba 2015) on plain tensors, with global gradient-norm clipping.
//!
//! Written here rather than using tch's optimizer because tch 0.26 exposes no way to read or
//! write the C++ optimizer's moment buffers, and a checkpoint must restore them bit-identically.
//! Here the moments are ordinary tensors in the same (name-sorted) order as the parameters.
//!
//! Update, for step t = 1, 2, ...:
//! m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
//! p -= lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps).

use tch::{Kind, Tensor};

/// Adam's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    /// The `[learner]` defaults (`lr`, `adam_beta1`, `adam_beta2`, `adam_eps`).
    fn default() -> Self {
        crate::config::LearnerConfig::default().adam_config()
    }
}

/// The optimizer and its state.
pub struct Adam {
    pub cfg: AdamConfig,
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken (t of the bias correction).
    pub step: u64,
}

impl Adam {
    /// An optimizer over `params` (name, tensor), which must be in a fixed order.
    pub fn new(params: Vec<(String, Tensor)>, cfg: AdamConfig) -> Self {
        let m = params
            .iter()
            .map(|(_, p)| p.zeros_like().detach())
            .collect();
        let v = params
            .iter()
            .map(|(_, p)| p.zeros_like().detach())
            .collect();
        Adam {
            cfg,
            params,
            m,
            v,
            step: 0,
        }
    }

    pub fn params(&self) -> &[(String, Tensor)] {
        &self.params
    }

    /// First and second moments, named `adam_m/<param>` and `adam_v/<param>`.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.params.len());
        for ((name, _), m) in self.params.iter().zip(&self.m) {
            out.push((format!("adam_m/{name}"), m.shallow_clone()));
        }
        for ((name, _), v) in self.params.iter().zip(&self.v) {
            out.push((format!("adam_v/{name}"), v.shallow_clone()));
        }
        out
    }

    /// Sets every parameter's gradient to zero (defined or not).
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// The global L2 norm of all gradients (undefined gradients count as zero).
    pub fn grad_norm(&self) -> f64 {
        let _guard = tch::no_grad_guard();
        let mut sq = 0.0;
        for (_, p) in &self.params {
            let g = p.grad();
            if g.defined() {
                sq += g.square().sum(Kind::Double).double_value(&[]);
            }
        }
        sq.sqrt()
    }

    /// Scales gradients so their global norm is at most `max_norm` (no-op when <= 0 or already
    /// small enough). Returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let norm = self.grad_norm();
        if max_norm > 0.0 && norm > max_norm {
            let scale = max_norm / (norm + 1e-6);
            let _guard = tch::no_grad_guard();
            for (_, p) in &self.params {
                let mut g = p.grad();
                if g.defined() {
                    let _ = g.g_mul_scalar_(scale);
                }
            }
        }
        norm
    }

    /// One Adam step on the current gradients (parameters without a gradient are left alone,
    /// their moments unchanged).
    pub fn step(&mut self) {
        self.step += 1;
        let c = self.cfg;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let _guard = tch::no_grad_guard();
        for (((_, p), m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
            let g = p.grad();
            if !g.defined() {
                continue;
            }
            let _ = m.g_mul_scalar_(c.beta1);
            let _ = m.g_add_(&(&g * (1.0 - c.beta1)));
            let _ = v.g_mul_scalar_(c.beta2);
            let _ = v.g_add_(&(g.square() * (1.0 - c.beta2)));
            let denom = (&*v * (1.0 / bc2)).sqrt() + c.eps;
            let update = (&*m * (c.lr / bc1)) / denom;
            let _ = p.g_sub_(&update);
        }
    }
}
