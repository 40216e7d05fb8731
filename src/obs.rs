//! Observations: one shape type ([`ObsSpec`]), one owned value ([`Obs`]) and one borrowed
//! view ([`ObsRef`]), shared by the env, the replay, the agent and the training loop.
//!
//! Pixels are u8, channel-first (`channels x height x width`, oldest frame first in a stack);
//! states are f32 vectors. The same types describe one observation, one frame of it (the
//! replay's unit of storage) and a batch of `n` observations (their data concatenated).

use serde::{Deserialize, Serialize};

/// Shape of an observation: the env's observation spec, the agent's input shape, and (for
/// one frame) what a replay slot holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ObsSpec {
    /// `channels x height x width` u8, channel-first, oldest frame first.
    Pixels {
        /// 3 per RGB frame.
        channels: usize,
        /// Rows.
        height: usize,
        /// Columns.
        width: usize,
    },
    /// A vector of `dim` f32.
    State {
        /// Length.
        dim: usize,
    },
}

impl ObsSpec {
    /// Numbers per observation (`channels * height * width`, or `dim`).
    pub fn numel(&self) -> usize {
        match *self {
            ObsSpec::Pixels {
                channels,
                height,
                width,
            } => channels * height * width,
            ObsSpec::State { dim } => dim,
        }
    }

    /// [`ObsSpec::numel`], or `None` where the product of the dimensions overflows (a
    /// corrupt file's sizes).
    pub fn checked_numel(&self) -> Option<usize> {
        match *self {
            ObsSpec::Pixels {
                channels,
                height,
                width,
            } => channels.checked_mul(height)?.checked_mul(width),
            ObsSpec::State { dim } => Some(dim),
        }
    }

    /// True for pixels.
    pub fn is_pixels(&self) -> bool {
        matches!(self, ObsSpec::Pixels { .. })
    }

    /// Bytes per number: 1 for pixels (u8), 4 for state (f32).
    pub fn elem_bytes(&self) -> usize {
        match self {
            ObsSpec::Pixels { .. } => 1,
            ObsSpec::State { .. } => 4,
        }
    }

    /// `"pixels"` or `"state"`.
    pub fn kind_name(&self) -> &'static str {
        if self.is_pixels() { "pixels" } else { "state" }
    }
}

/// An owned observation (or frame, or batch of observations).
#[derive(Debug, Clone, PartialEq)]
pub enum Obs {
    /// u8 pixels, channel-first.
    Pixels(Vec<u8>),
    /// f32 state numbers.
    State(Vec<f32>),
}

impl Obs {
    /// `n` zeroed observations of shape `spec`, concatenated.
    pub fn zeros(spec: ObsSpec, n: usize) -> Obs {
        match spec {
            ObsSpec::Pixels { .. } => Obs::Pixels(vec![0; n * spec.numel()]),
            ObsSpec::State { .. } => Obs::State(vec![0.0; n * spec.numel()]),
        }
    }

    /// A borrowed view of the whole data.
    pub fn view(&self) -> ObsRef<'_> {
        match self {
            Obs::Pixels(p) => ObsRef::Pixels(p),
            Obs::State(s) => ObsRef::State(s),
        }
    }

    /// The pixel bytes, if pixels.
    pub fn pixels(&self) -> Option<&[u8]> {
        self.view().pixels()
    }

    /// The state numbers, if state.
    pub fn state(&self) -> Option<&[f32]> {
        self.view().state()
    }

    /// Numbers held (bytes for pixels, floats for state).
    pub fn len(&self) -> usize {
        self.view().len()
    }

    /// Holds no numbers.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True for pixels.
    pub fn is_pixels(&self) -> bool {
        matches!(self, Obs::Pixels(_))
    }
}

impl<'a> From<&'a Obs> for ObsRef<'a> {
    fn from(o: &'a Obs) -> ObsRef<'a> {
        o.view()
    }
}

/// A borrowed observation (or frame, or batch of observations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObsRef<'a> {
    /// u8 pixels, channel-first.
    Pixels(&'a [u8]),
    /// f32 state numbers.
    State(&'a [f32]),
}

impl<'a> ObsRef<'a> {
    /// The pixel bytes, if pixels.
    pub fn pixels(self) -> Option<&'a [u8]> {
        match self {
            ObsRef::Pixels(p) => Some(p),
            ObsRef::State(_) => None,
        }
    }

    /// The state numbers, if state.
    pub fn state(self) -> Option<&'a [f32]> {
        match self {
            ObsRef::State(s) => Some(s),
            ObsRef::Pixels(_) => None,
        }
    }

    /// Numbers held (bytes for pixels, floats for state).
    pub fn len(self) -> usize {
        match self {
            ObsRef::Pixels(p) => p.len(),
            ObsRef::State(s) => s.len(),
        }
    }

    /// Holds no numbers.
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// True for pixels.
    pub fn is_pixels(self) -> bool {
        matches!(self, ObsRef::Pixels(_))
    }

    /// `"pixels"` or `"state"`.
    pub fn kind_name(self) -> &'static str {
        if self.is_pixels() { "pixels" } else { "state" }
    }

    /// Whether this is data of `spec`'s kind (pixels for pixels, state for state).
    pub fn is_kind_of(self, spec: ObsSpec) -> bool {
        self.is_pixels() == spec.is_pixels()
    }

    /// An owned copy.
    pub fn to_obs(self) -> Obs {
        match self {
            ObsRef::Pixels(p) => Obs::Pixels(p.to_vec()),
            ObsRef::State(s) => Obs::State(s.to_vec()),
        }
    }
}
