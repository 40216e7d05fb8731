//! Adam over one flat parameter buffer, with its state in plain tensors so that it can be
//! checkpointed and restored bit-identically (tch's `nn::Optimizer` does not expose its state).

use tch::Tensor;

/// Adam (Kingma and Ba 2015) with optional classic L2 weight decay (`g += wd * theta`,
/// as `torch.optim.Adam(weight_decay=...)`).
pub struct Adam {
    /// First moment, flat, like the parameters.
    pub m: Tensor,
    /// Second moment, flat.
    pub v: Tensor,
    /// Number of steps taken (for bias correction).
    pub step: i64,
    /// Learning rate.
    pub lr: f64,
    /// beta1.
    pub beta1: f64,
    /// beta2.
    pub beta2: f64,
    /// epsilon.
    pub eps: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
}

impl Adam {
    /// Zero state shaped like `params` (a flat f32 tensor).
    pub fn new(params: &Tensor, lr: f64, beta1: f64, beta2: f64, eps: f64, wd: f64) -> Self {
        Adam {
            m: params.zeros_like(),
            v: params.zeros_like(),
            step: 0,
            lr,
            beta1,
            beta2,
            eps,
            weight_decay: wd,
        }
    }

    /// One step: `params` is the flat parameter tensor, `grad` the flat gradient (consumed: it
    /// is used as scratch space). Seven passes over the buffer, no per-layer loop.
    pub fn step(&mut self, params: &Tensor, mut grad: Tensor) {
        tch::no_grad(|| {
            self.step += 1;
            let t = self.step as i32;
            let bc1 = 1.0 - self.beta1.powi(t);
            let bc2 = 1.0 - self.beta2.powi(t);
            if self.weight_decay != 0.0 {
                let _ = grad.g_add_(&(params * self.weight_decay));
            }
            let _ = self.m.lerp_(&grad, 1.0 - self.beta1);
            let _ = grad.square_();
            let _ = self.v.lerp_(&grad, 1.0 - self.beta2);
            // p -= lr/bc1 * m / (sqrt(v)/sqrt(bc2) + eps)
            //    = m / ((sqrt(v) + eps*sqrt(bc2)) * (-bc1 / (lr*sqrt(bc2))))
            let sbc2 = bc2.sqrt();
            let mut denom = self.v.sqrt();
            let _ = denom.g_add_scalar_(self.eps * sbc2);
            let _ = denom.g_mul_scalar_(-bc1 / (self.lr * sbc2));
            let mut p = params.shallow_clone();
            let _ = p.addcdiv_(&self.m, &denom);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    /// Reference Adam written out per element in f64.
    #[test]
    fn matches_reference_adam() {
        tch::set_num_threads(1);
        let p0 = [0.5f32, -1.0, 2.0];
        let grads = [[0.1f32, -0.2, 0.3], [0.05, 0.4, -0.1], [-0.3, 0.0, 0.2]];
        let p = Tensor::from_slice(&p0);
        let mut adam = Adam::new(&p, 0.01, 0.9, 0.999, 1e-8, 0.1);
        let mut rp: Vec<f64> = p0.iter().map(|&x| x as f64).collect();
        let (mut m, mut v) = (vec![0f64; 3], vec![0f64; 3]);
        for (t, g) in grads.iter().enumerate() {
            adam.step(&p, Tensor::from_slice(g));
            let t = (t + 1) as i32;
            for i in 0..3 {
                let gi = g[i] as f64 + 0.1 * rp[i];
                m[i] = 0.9 * m[i] + 0.1 * gi;
                v[i] = 0.999 * v[i] + 0.001 * gi * gi;
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let vh = v[i] / (1.0 - 0.999f64.powi(t));
                rp[i] -= 0.01 * mh / (vh.sqrt() + 1e-8);
            }
        }
        let got: Vec<f32> = Vec::try_from(&p.to_kind(Kind::Float)).unwrap();
        for i in 0..3 {
            assert!(
                (got[i] as f64 - rp[i]).abs() < 1e-6,
                "{i}: {} vs {}",
                got[i],
                rp[i]
            );
        }
        assert_eq!(adam.step, 3);
    }
}
