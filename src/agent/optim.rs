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
    /// may be used as scratch space). On the CPU (contiguous f32 buffers, as the agent's are)
    /// it is one fused pass over the four buffers ([`fused_adam`]); elsewhere (CUDA) seven
    /// tensor passes over the buffer ([`Adam::step_tensors`]). Both compute the same
    /// expressions in the same order.
    pub fn step(&mut self, params: &Tensor, grad: Tensor) {
        let cpu_f32 = |t: &Tensor| {
            t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float && t.is_contiguous()
        };
        let n = params.numel();
        let fused = [params, &grad, &self.m, &self.v]
            .iter()
            .all(|t| cpu_f32(t) && t.numel() == n)
            && n > 0;
        if !fused {
            return self.step_tensors(params, grad);
        }
        self.step += 1;
        let c = self.consts();
        // SAFETY: the four tensors are distinct contiguous f32 CPU buffers of `n` elements
        // (`m` and `v` are this optimiser's own, `grad` was handed over, `params` is the
        // caller's parameter buffer, which no autograd graph still reads: the gradient that
        // is applied here has been computed). Nothing else touches them during the call.
        unsafe {
            let slice = |t: &Tensor| std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n);
            let (p, g, m, v) = (slice(params), slice(&grad), slice(&self.m), slice(&self.v));
            assert!(
                distinct(&[p.as_ptr(), g.as_ptr(), m.as_ptr(), v.as_ptr()]),
                "Adam buffers alias"
            );
            let threads = usize::try_from(tch::get_num_threads()).unwrap_or(1);
            fused_adam(p, g, m, v, &c, threads);
        }
    }

    /// The step's scalars after incrementing `step`.
    fn consts(&self) -> StepConsts {
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let sbc2 = bc2.sqrt();
        StepConsts {
            weight_decay: self.weight_decay as f32,
            w1: (1.0 - self.beta1) as f32,
            w2: (1.0 - self.beta2) as f32,
            eps: (self.eps * sbc2) as f32,
            scale: (-bc1 / (self.lr * sbc2)) as f32,
        }
    }

    /// [`Adam::step`] as seven tensor passes (any device). Public for the benches and tests
    /// that compare it with the fused CPU pass.
    #[doc(hidden)]
    pub fn step_tensors(&mut self, params: &Tensor, mut grad: Tensor) {
        tch::no_grad(|| {
            self.step += 1;
            let c = self.consts();
            if self.weight_decay != 0.0 {
                let _ = grad.g_add_(&(params * c.weight_decay as f64));
            }
            let _ = self.m.lerp_(&grad, c.w1 as f64);
            let _ = grad.square_();
            let _ = self.v.lerp_(&grad, c.w2 as f64);
            // p -= lr/bc1 * m / (sqrt(v)/sqrt(bc2) + eps)
            //    = m / ((sqrt(v) + eps*sqrt(bc2)) * (-bc1 / (lr*sqrt(bc2))))
            let mut denom = self.v.sqrt();
            let _ = denom.g_add_scalar_(c.eps as f64);
            let _ = denom.g_mul_scalar_(c.scale as f64);
            let mut p = params.shallow_clone();
            let _ = p.addcdiv_(&self.m, &denom);
        });
    }
}

/// The scalars of one Adam step, in f32 as the tensor kernels use them.
#[derive(Clone, Copy, Debug)]
pub struct StepConsts {
    /// L2 weight decay.
    pub weight_decay: f32,
    /// `1 - beta1`, the first moment's lerp weight.
    pub w1: f32,
    /// `1 - beta2`, the second moment's lerp weight.
    pub w2: f32,
    /// `eps * sqrt(1 - beta2^t)`.
    pub eps: f32,
    /// `-(1 - beta1^t) / (lr * sqrt(1 - beta2^t))`: the step is `m / ((sqrt(v) + eps) * scale)`.
    pub scale: f32,
}

fn distinct(ptrs: &[*const f32]) -> bool {
    ptrs.iter()
        .enumerate()
        .all(|(i, a)| ptrs[i + 1..].iter().all(|b| a != b))
}

/// libtorch's `lerp` for a scalar weight: `a + w (b - a)` below 0.5, `b - (b - a)(1 - w)` from it.
#[inline(always)]
fn lerp(a: f32, b: f32, w: f32) -> f32 {
    if w < 0.5 {
        a + w * (b - a)
    } else {
        b - (b - a) * (1.0 - w)
    }
}

#[inline(always)]
fn adam_pass(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &StepConsts) {
    let wd = c.weight_decay;
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = if wd != 0.0 { g + *p * wd } else { g };
        let mi = lerp(*m, g, c.w1);
        let vi = lerp(*v, g * g, c.w2);
        *m = mi;
        *v = vi;
        *p += mi / ((vi.sqrt() + c.eps) * c.scale);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn adam_pass_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &StepConsts) {
    adam_pass(p, g, m, v, c)
}

/// Fewest elements per thread worth a thread of their own.
const PER_THREAD_MIN: usize = 1 << 16;

/// One Adam step over flat f32 buffers in a single pass (reads `p, g, m, v`, writes `p, m, v`),
/// the work of [`Adam::step_tensors`]'s seven passes. Uses AVX2 where the CPU has it, and
/// splits the buffers between up to `threads` threads (at least 64k elements each; the agent
/// passes libtorch's intra-op thread count).
pub fn fused_adam(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: &StepConsts,
    threads: usize,
) {
    assert!(g.len() == p.len() && m.len() == p.len() && v.len() == p.len());
    let run = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { adam_pass_avx2(p, g, m, v, c) };
        }
        adam_pass(p, g, m, v, c)
    };
    let parts = threads.min(p.len() / PER_THREAD_MIN).max(1);
    if parts == 1 {
        return run(p, g, m, v);
    }
    let chunk = p.len().div_ceil(parts);
    std::thread::scope(|s| {
        let mut chunks = p
            .chunks_mut(chunk)
            .zip(g.chunks(chunk))
            .zip(m.chunks_mut(chunk))
            .zip(v.chunks_mut(chunk));
        let (((p0, g0), m0), v0) = chunks.next().expect("a first chunk");
        for (((p, g), m), v) in chunks {
            s.spawn(move || run(p, g, m, v));
        }
        run(p0, g0, m0, v0);
    });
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

    fn max_rel_diff(a: &Tensor, b: &Tensor) -> f64 {
        let d = (a - b).abs().max().double_value(&[]);
        d / b.abs().max().double_value(&[]).max(1e-30)
    }

    /// The fused CPU pass and the seven tensor passes agree on parameters and both moments,
    /// with and without weight decay, over a buffer split between threads with a ragged tail.
    #[test]
    fn fused_pass_matches_the_tensor_passes() {
        tch::manual_seed(3);
        let n = 3 * PER_THREAD_MIN as i64 + 12_345;
        for wd in [0.0, 0.01] {
            let p0 = Tensor::randn([n], (Kind::Float, tch::Device::Cpu));
            let (pf, pt) = (p0.copy(), p0.copy());
            let mut fused = Adam::new(&pf, 1e-3, 0.9, 0.999, 1e-8, wd);
            let mut tens = Adam::new(&pt, 1e-3, 0.9, 0.999, 1e-8, wd);
            for _ in 0..5 {
                let g = Tensor::randn([n], (Kind::Float, tch::Device::Cpu)) * 0.1;
                fused.step(&pf, g.copy());
                tens.step_tensors(&pt, g);
            }
            assert!(max_rel_diff(&pf, &pt) < 1e-6, "params, wd {wd}");
            assert!(max_rel_diff(&fused.m, &tens.m) < 1e-6, "m, wd {wd}");
            assert!(max_rel_diff(&fused.v, &tens.v) < 1e-6, "v, wd {wd}");
            assert!(max_rel_diff(&pf, &p0) > 1e-4, "the steps moved nothing");
            // The same step split 1 to 4 ways gives the same bits.
            let g = Tensor::randn([n], (Kind::Float, tch::Device::Cpu));
            let mut outs = Vec::new();
            for threads in 1..=4 {
                let (p, m, v) = (pf.copy(), fused.m.copy(), fused.v.copy());
                let as_vec = |t: &Tensor| Vec::<f32>::try_from(t).unwrap();
                let (mut p, gv, mut m, mut v) = (as_vec(&p), as_vec(&g), as_vec(&m), as_vec(&v));
                let mut a = Adam::new(&pf, 1e-3, 0.9, 0.999, 1e-8, wd);
                a.step = 6;
                fused_adam(&mut p, &gv, &mut m, &mut v, &a.consts(), threads);
                outs.push((p, m, v));
            }
            assert!(outs.iter().all(|o| *o == outs[0]));
        }
    }
}
