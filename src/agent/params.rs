//! Flat parameter storage.
//!
//! Each network group (encoder, critic, actor) keeps all its parameters in one contiguous f32
//! tensor; the per-layer weights are views into it. This makes the optimiser step, the soft
//! target update (`lerp_`) and checkpointing one operation over one buffer each, instead of one
//! per layer. Non-trainable state (batch-norm running statistics) lives in a second flat buffer.

use tch::{Device, Kind, Tensor};

use super::noise::AgentRng;

/// One named tensor inside a flat buffer.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Entry {
    /// Dotted name, e.g. `conv0.weight` (PyTorch-style).
    pub name: String,
    /// Shape of the view.
    pub shape: Vec<i64>,
    /// Element offset in the flat buffer.
    pub offset: i64,
}

impl Entry {
    /// Number of elements.
    pub fn numel(&self) -> i64 {
        // Saturating: a declared size past any memory is refused by its count, not wrapped.
        self.shape.iter().fold(1i64, |n, &d| n.saturating_mul(d))
    }
}

/// How a parameter is initialised.
#[derive(Clone, Copy, Debug)]
pub enum Init {
    /// Uniform in [-b, b].
    Uniform(f64),
    /// Every element equal to the value.
    Const(f64),
}

/// Collects parameter and buffer declarations, then allocates them.
#[derive(Default)]
pub struct Builder {
    params: Vec<(Entry, Init)>,
    buffers: Vec<(Entry, f64)>,
    p_len: i64,
    b_len: i64,
}

impl Builder {
    /// Elements declared so far, parameters and buffers.
    pub fn numel(&self) -> i64 {
        self.p_len.saturating_add(self.b_len)
    }

    /// Declares a trainable parameter; returns its index.
    pub fn param(&mut self, name: &str, shape: &[i64], init: Init) -> usize {
        let e = Entry {
            name: name.to_string(),
            shape: shape.to_vec(),
            offset: self.p_len,
        };
        self.p_len = self.p_len.saturating_add(e.numel());
        self.params.push((e, init));
        self.params.len() - 1
    }

    /// Declares a non-trainable buffer filled with `value`; returns its index.
    pub fn buffer(&mut self, name: &str, shape: &[i64], value: f64) -> usize {
        let e = Entry {
            name: name.to_string(),
            shape: shape.to_vec(),
            offset: self.b_len,
        };
        self.b_len = self.b_len.saturating_add(e.numel());
        self.buffers.push((e, value));
        self.buffers.len() - 1
    }

    /// Allocates and initialises (on the host, from `rng`, so that a seed fixes the weights
    /// whatever the device), then moves to `device`.
    pub fn build(self, rng: &mut AgentRng, device: Device) -> ParamSet {
        let mut host = vec![0f32; self.p_len as usize];
        for (e, init) in &self.params {
            let s = &mut host[e.offset as usize..(e.offset + e.numel()) as usize];
            match *init {
                Init::Uniform(b) => s
                    .iter_mut()
                    .for_each(|v| *v = rng.uniform_range(-b, b) as f32),
                Init::Const(c) => s.iter_mut().for_each(|v| *v = c as f32),
            }
        }
        let mut bhost = vec![0f32; self.b_len as usize];
        for (e, val) in &self.buffers {
            bhost[e.offset as usize..(e.offset + e.numel()) as usize]
                .iter_mut()
                .for_each(|v| *v = *val as f32);
        }
        let data = Tensor::from_slice(&host).to_device(device);
        let buf = Tensor::from_slice(&bhost).to_device(device);
        let entries: Vec<Entry> = self.params.into_iter().map(|(e, _)| e).collect();
        let buf_entries: Vec<Entry> = self.buffers.into_iter().map(|(e, _)| e).collect();
        ParamSet::from_parts(data, entries, buf, buf_entries, true)
    }
}

/// A flat parameter buffer with per-layer views, plus a flat buffer of non-trainable state.
pub struct ParamSet {
    /// All parameters, flat, f32. Never requires grad itself.
    pub data: Tensor,
    /// Views into `data`, one per entry (leaves that require grad for online networks).
    pub views: Vec<Tensor>,
    /// Layout of `data`.
    pub entries: Vec<Entry>,
    /// Non-trainable state (batch-norm running statistics), flat.
    pub buf: Tensor,
    /// Views into `buf`.
    pub buf_views: Vec<Tensor>,
    /// Layout of `buf`.
    pub buf_entries: Vec<Entry>,
}

fn make_views(data: &Tensor, entries: &[Entry], grad: bool) -> Vec<Tensor> {
    entries
        .iter()
        .map(|e| {
            let v = data.narrow(0, e.offset, e.numel()).view(e.shape.as_slice());
            if grad { v.set_requires_grad(true) } else { v }
        })
        .collect()
}

impl ParamSet {
    fn from_parts(
        data: Tensor,
        entries: Vec<Entry>,
        buf: Tensor,
        buf_entries: Vec<Entry>,
        grad: bool,
    ) -> Self {
        let views = make_views(&data, &entries, grad);
        let buf_views = make_views(&buf, &buf_entries, false);
        ParamSet {
            data,
            views,
            entries,
            buf,
            buf_views,
            buf_entries,
        }
    }

    /// A deep copy whose views do not require grad (a target network).
    pub fn target_copy(&self) -> ParamSet {
        let data = self.data.detach().copy();
        let buf = self.buf.detach().copy();
        ParamSet::from_parts(
            data,
            self.entries.clone(),
            buf,
            self.buf_entries.clone(),
            false,
        )
    }

    /// Total number of trainable elements.
    pub fn numel(&self) -> i64 {
        self.entries.iter().map(Entry::numel).sum()
    }

    /// `self <- tau * online + (1 - tau) * self`, for parameters and buffers.
    pub fn soft_update_from(&mut self, online: &ParamSet, tau: f64) {
        tch::no_grad(|| {
            if self.numel() > 0 {
                let _ = self.data.lerp_(&online.data, tau);
            }
            if !self.buf_entries.is_empty() {
                let _ = self.buf.lerp_(&online.buf, tau);
            }
        });
    }

    /// The gradients of `loss` with respect to all views, concatenated into one flat tensor
    /// laid out like `data` (zeros for views the loss does not reach). `None` for an empty set.
    pub fn flat_grad_of(loss: &Tensor, sets: &[&ParamSet]) -> Vec<Option<Tensor>> {
        let inputs: Vec<&Tensor> = sets.iter().flat_map(|s| s.views.iter()).collect();
        if inputs.is_empty() {
            return sets.iter().map(|_| None).collect();
        }
        let grads = Tensor::run_backward(&[loss], &inputs, false, false);
        let mut out = Vec::with_capacity(sets.len());
        let mut k = 0;
        for s in sets {
            let n = s.views.len();
            if n == 0 {
                out.push(None);
                continue;
            }
            let parts: Vec<Tensor> = grads[k..k + n]
                .iter()
                .zip(&s.views)
                .map(|(g, v)| {
                    if g.defined() {
                        g.reshape([-1])
                    } else {
                        v.zeros_like().reshape([-1])
                    }
                })
                .collect();
            out.push(Some(Tensor::cat(&parts, 0)));
            k += n;
        }
        out
    }

    /// Named contiguous copies of every parameter and buffer, on the CPU (for export).
    pub fn named_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .entries
            .iter()
            .zip(&self.views)
            .map(|(e, t)| {
                (
                    format!("{prefix}{}", e.name),
                    t.detach().to_device(Device::Cpu).copy(),
                )
            })
            .collect();
        v.extend(self.buf_entries.iter().zip(&self.buf_views).map(|(e, t)| {
            (
                format!("{prefix}{}", e.name),
                t.to_device(Device::Cpu).copy(),
            )
        }));
        v
    }

    /// The layout as `(name, shape)` pairs, parameters then buffers (for checkpoint checks).
    pub fn layout(&self) -> Vec<(String, Vec<i64>)> {
        self.entries
            .iter()
            .chain(&self.buf_entries)
            .map(|e| (e.name.clone(), e.shape.clone()))
            .collect()
    }

    /// Kind of the flat storage.
    pub fn kind(&self) -> Kind {
        self.data.kind()
    }
}
