//! Frame-deduplicated replay buffer for pixel and state observations, with n-step returns.
//!
//! # Storage model
//!
//! The buffer is a ring of `capacity + 1` *slots*. Every call to
//! [`start_episode`](ReplayBuffer::start_episode) or [`push`](ReplayBuffer::push) fills one
//! slot with one frame (a single rendered `3 x H x W` u8 image, or one f32 state vector) and,
//! for `push`, the action, reward and env discount of the step that led to that frame. A
//! stacked observation is rebuilt from the `frame_stack` most recent frames of its episode at
//! sample time; at the start of an episode the first frame is repeated, exactly as the env's
//! frame-stack wrapper does (oldest frame first). A 64x64 pixel transition thus costs one
//! 12,288-byte frame plus 13 bytes of bookkeeping (for a 1-d action), instead of two 9-frame
//! stacks.
//!
//! # Transition ids
//!
//! Slots are numbered by a global counter that never wraps (`u64`), starting at 0 and
//! increasing by one per `start_episode` or `push`. The transition *id* is the slot number of
//! its observation: transition `s` has observation frame `s`, action and reward stored at slot
//! `s + 1`, and its (n-step) next observation at slot `s + k`. A transition is *available*
//! (counted by [`len`](ReplayBuffer::len), returned by [`ids`](ReplayBuffer::ids), drawn by
//! [`sample`](ReplayBuffer::sample)) when
//! - every frame it references (its observation stack, clamped at the episode start, up to the
//!   next observation `s + k`) is still in the ring, so overwriting old data never yields a
//!   stack that mixes two episodes or a lost next frame, and
//! - its n-step window is complete: `n` further steps were pushed, or the episode ended
//!   (`last`) after `k < n` steps.
//!
//! Because each episode's first frame takes a slot too, the ring keeps at most `capacity`
//! transitions; for episodes of length `T` about `capacity * T / (T + 1)` of them.
//!
//! # n-step returns
//!
//! With `k` the steps in the window (`n`, or fewer when the episode ends first),
//! `reward = sum_{j<k} r_j * prod_{i<j} (gamma * d_i)` and
//! `discount = prod_{j<k} (gamma * d_j)`, where `d` is the env discount pushed with each step.
//! A time limit is not terminal (`d = 1`, `last = true`): the bootstrap uses `gamma^k` from
//! the last next-observation. A true terminal has `d = 0`, which zeroes the bootstrap.
//!
//! # Randomness and resume
//!
//! The caller owns the RNG and passes it to [`sample`](ReplayBuffer::sample); any
//! [`rand::Rng`] works. To continue the identical sample sequence after a resume use
//! [`ReplayRng`] and [`save_with_rng`](ReplayBuffer::save_with_rng) /
//! [`load_with_rng`](ReplayBuffer::load_with_rng), which store its state in the file.

mod error;
mod io;
mod rng;

pub use error::ReplayError;
pub use rng::ReplayRng;

pub use crate::obs::{Obs, ObsRef, ObsSpec};

/// Flag bit: the slot holds the first frame of an episode (no step leads to it).
const FIRST: u8 = 1;
/// Flag bit: the step into this slot was the episode's last (`last = true` in `push`).
const LAST: u8 = 2;

/// Configuration of a [`ReplayBuffer`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayConfig {
    /// Ring capacity in transitions (the ring has `capacity + 1` frame slots).
    pub capacity: usize,
    /// What one frame (one slot) holds: the [`ObsSpec`] of a single frame, e.g. 3 channels
    /// for one RGB image of a stack (or the whole stack when every step renders all of it),
    /// or the state vector.
    pub obs: ObsSpec,
    /// Frames per stacked observation: 3 for pixels, 1 for state.
    pub frame_stack: usize,
    /// Length of an action vector.
    pub action_dim: usize,
    /// Steps per n-step return (1 = ordinary one-step TD).
    pub n_step: usize,
    /// Discount factor of the n-step sum and bootstrap.
    pub gamma: f32,
}

impl ReplayConfig {
    /// Pixel replay: 3-channel `height x width` frames, stacks of 3, one-step returns.
    pub fn pixels(capacity: usize, height: usize, width: usize, action_dim: usize) -> Self {
        ReplayConfig {
            capacity,
            obs: ObsSpec::Pixels {
                channels: 3,
                height,
                width,
            },
            frame_stack: 3,
            action_dim,
            n_step: 1,
            gamma: 0.99,
        }
    }

    /// State replay: `dim`-long f32 observations, no stacking, one-step returns.
    pub fn state(capacity: usize, dim: usize, action_dim: usize) -> Self {
        ReplayConfig {
            capacity,
            obs: ObsSpec::State { dim },
            frame_stack: 1,
            action_dim,
            n_step: 1,
            gamma: 0.99,
        }
    }

    /// Elements of one stacked observation in a [`Batch`] row (`frame_stack * frame_len`).
    pub fn obs_len(&self) -> usize {
        self.frame_stack * self.obs.numel()
    }

    /// Checks that the configuration is usable.
    pub fn validate(&self) -> Result<(), ReplayError> {
        let bad = |why: String| Err(ReplayError::InvalidConfig(why));
        if self.capacity == 0 {
            return bad("capacity must be at least 1".into());
        }
        let Some(frame) = self.obs.checked_numel() else {
            return bad(format!("{:?} is too large to address", self.obs));
        };
        if frame == 0 {
            return bad(format!("{:?} has an empty frame", self.obs));
        }
        if self.frame_stack == 0 || self.frame_stack > MAX_STACK {
            return bad(format!("frame_stack must be in 1..={MAX_STACK}"));
        }
        if frame.checked_mul(self.frame_stack).is_none() {
            return bad(format!(
                "a stack of {} frames of {:?} is too large to address",
                self.frame_stack, self.obs
            ));
        }
        if self.n_step == 0 || self.n_step > MAX_STACK {
            return bad(format!("n_step must be in 1..={MAX_STACK}"));
        }
        if !(self.gamma.is_finite() && (0.0..=1.0).contains(&self.gamma)) {
            return bad(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if checked_slot_bytes(self)
            .and_then(|slot| (self.capacity as u64).checked_add(1)?.checked_mul(slot))
            .is_none_or(|b| b > isize::MAX as u64)
        {
            return bad(format!(
                "capacity {} is too large to address",
                self.capacity
            ));
        }
        Ok(())
    }
}

/// The most frames one stack, or rewards one n-step return, spans: far past any episode (1000
/// env steps), and low enough that a stack's or a batch's size cannot overflow.
pub const MAX_STACK: usize = 1 << 16;

/// A sampled batch in contiguous, row-major buffers, ready for `tch::Tensor::from_slice`.
///
/// `obs` and `next_obs` hold `size` stacked observations each, concatenated: for pixels
/// `size * frame_stack * channels * height * width` bytes (row `b` is a
/// `frame_stack*channels x height x width` stack, oldest frame first), for state
/// `size * frame_stack * dim` floats.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Rows in the batch.
    pub size: usize,
    /// Stacked observations.
    pub obs: Obs,
    /// Stacked observations after k steps.
    pub next_obs: Obs,
    /// Actions, `size * action_dim`.
    pub action: Vec<f32>,
    /// n-step discounted sum of the raw (unscaled) rewards, `size`.
    pub reward: Vec<f32>,
    /// Multiplier of the bootstrap value: `gamma^k * product of env discounts`, `size`.
    pub discount: Vec<f32>,
    /// Transition id of each row (see the module docs), `size`.
    pub ids: Vec<u64>,
}

impl Batch {
    /// Buffers for `size` rows of transitions from a buffer configured by `cfg`.
    pub fn new(cfg: &ReplayConfig, size: usize) -> Batch {
        let obs = Obs::zeros(cfg.obs, size * cfg.frame_stack);
        Batch {
            size,
            next_obs: obs.clone(),
            obs,
            action: vec![0.0; size * cfg.action_dim],
            reward: vec![0.0; size],
            discount: vec![0.0; size],
            ids: vec![0; size],
        }
    }

    fn check(&self, cfg: &ReplayConfig) -> Result<(), ReplayError> {
        let obs = self.size * cfg.obs_len();
        let obs_ok = |o: &Obs| o.view().is_kind_of(cfg.obs) && o.len() == obs;
        let ok = obs_ok(&self.obs)
            && obs_ok(&self.next_obs)
            && self.action.len() == self.size * cfg.action_dim
            && self.reward.len() == self.size
            && self.discount.len() == self.size
            && self.ids.len() == self.size;
        if ok {
            Ok(())
        } else {
            Err(ReplayError::BatchMismatch { size: self.size })
        }
    }
}

/// Bytes per ring slot: one frame, one action, reward, discount and the flags byte.
fn per_slot_bytes(cfg: &ReplayConfig) -> u64 {
    checked_slot_bytes(cfg).unwrap_or(u64::MAX)
}

/// [`per_slot_bytes`], or `None` where it overflows.
fn checked_slot_bytes(cfg: &ReplayConfig) -> Option<u64> {
    let frame = cfg.obs.checked_numel()?.checked_mul(cfg.obs.elem_bytes())?;
    let action = cfg.action_dim.checked_mul(4)?;
    u64::try_from(frame.checked_add(action)?.checked_add(4 + 4 + 1)?).ok()
}

/// The frame-deduplicated replay ring; see the [module docs](self) for the model.
#[derive(Debug)]
pub struct ReplayBuffer {
    cfg: ReplayConfig,
    /// Ring slots (`capacity + 1`).
    slots: usize,
    /// Elements per frame.
    frame_len: usize,
    /// `slots * frame_len` numbers: one frame per slot.
    frames: Obs,
    /// `slots * action_dim`: the action of the step into each slot.
    action: Vec<f32>,
    /// Reward of the step into each slot.
    reward: Vec<f32>,
    /// Env discount of the step into each slot.
    discount: Vec<f32>,
    /// [`FIRST`] / [`LAST`] bits per slot.
    flags: Vec<u8>,
    /// Global number of the next slot to write.
    head: u64,
    /// Global number of the oldest slot still held.
    tail: u64,
    /// Slots in `[tail, head)` flagged [`FIRST`].
    firsts: u64,
    /// An episode is open (started and not ended by `last`).
    open: bool,
}

impl ReplayBuffer {
    /// Creates a buffer, refusing with [`ReplayError::InsufficientMemory`] when
    /// [`bytes_needed`](Self::bytes_needed) exceeds `MemAvailable` (unchecked where
    /// `/proc/meminfo` cannot be read). Memory is reserved up front (zeroed pages, which the
    /// OS commits as the ring fills).
    pub fn new(cfg: ReplayConfig) -> Result<Self, ReplayError> {
        Self::with_memory_limit(cfg, crate::hw::mem_available())
    }

    /// Like [`new`](Self::new) but checks against `available` bytes (`None`: no check).
    pub fn with_memory_limit(
        cfg: ReplayConfig,
        available: Option<u64>,
    ) -> Result<Self, ReplayError> {
        cfg.validate()?;
        if let Some(available) = available {
            Self::check_memory(&cfg, available)?;
        }
        let slots = cfg.capacity + 1;
        let frame_len = cfg.obs.numel();
        Ok(ReplayBuffer {
            frames: Obs::zeros(cfg.obs, slots),
            action: vec![0.0; slots * cfg.action_dim],
            reward: vec![0.0; slots],
            discount: vec![0.0; slots],
            flags: vec![0; slots],
            slots,
            frame_len,
            head: 0,
            tail: 0,
            firsts: 0,
            open: false,
            cfg,
        })
    }

    /// Bytes a full buffer for `cfg` occupies (frames plus per-step bookkeeping).
    pub fn bytes_needed(cfg: &ReplayConfig) -> u64 {
        (cfg.capacity as u64 + 1) * per_slot_bytes(cfg) + std::mem::size_of::<Self>() as u64
    }

    /// The largest capacity whose buffer fits in 90% of `available` bytes.
    pub fn suggested_capacity(cfg: &ReplayConfig, available: u64) -> usize {
        let budget = available / 10 * 9;
        let fixed = std::mem::size_of::<Self>() as u64;
        let slots = budget.saturating_sub(fixed) / per_slot_bytes(cfg);
        slots.saturating_sub(1).min(usize::MAX as u64) as usize
    }

    /// `Ok` when a buffer for `cfg` fits in `available` bytes, else
    /// [`ReplayError::InsufficientMemory`] with the bytes needed and a capacity that fits.
    pub fn check_memory(cfg: &ReplayConfig, available: u64) -> Result<(), ReplayError> {
        let needed = Self::bytes_needed(cfg);
        if needed <= available {
            Ok(())
        } else {
            Err(ReplayError::InsufficientMemory {
                needed,
                available,
                capacity: cfg.capacity,
                suggested_capacity: Self::suggested_capacity(cfg, available),
            })
        }
    }

    /// The configuration.
    pub fn config(&self) -> &ReplayConfig {
        &self.cfg
    }

    /// Steps pushed since creation (slots written, including episode starts); the next slot id.
    pub fn total_slots_written(&self) -> u64 {
        self.head
    }

    fn pos(&self, g: u64) -> usize {
        (g % self.slots as u64) as usize
    }

    fn flag(&self, g: u64, bit: u8) -> bool {
        self.flags[self.pos(g)] & bit != 0
    }

    fn check_frame(&self, frame: ObsRef) -> Result<(), ReplayError> {
        if frame.is_kind_of(self.cfg.obs) && frame.len() == self.frame_len {
            Ok(())
        } else {
            Err(ReplayError::FrameMismatch {
                expected_kind: self.cfg.obs.kind_name(),
                expected_len: self.frame_len,
                got_kind: frame.kind_name(),
                got_len: frame.len(),
            })
        }
    }

    /// Claims the slot at `head`, dropping the oldest when the ring is full; returns its index.
    fn advance(&mut self) -> usize {
        if self.head - self.tail == self.slots as u64 {
            if self.flag(self.tail, FIRST) {
                self.firsts -= 1;
            }
            self.tail += 1;
        }
        let p = self.pos(self.head);
        self.head += 1;
        p
    }

    /// Copies `frame` (checked to be of the buffer's kind and length) into slot `p`.
    fn write_frame(&mut self, p: usize, frame: ObsRef) {
        let range = p * self.frame_len..(p + 1) * self.frame_len;
        match (&mut self.frames, frame) {
            (Obs::Pixels(d), ObsRef::Pixels(f)) => d[range].copy_from_slice(f),
            (Obs::State(d), ObsRef::State(f)) => d[range].copy_from_slice(f),
            _ => unreachable!("frame kind checked by check_frame"),
        }
    }

    /// Records the first observation of an episode (after reset). If the previous episode
    /// was never closed by a `push` with `last = true`, it is closed here as a truncation
    /// (its last step keeps the discount it was pushed with).
    pub fn start_episode(&mut self, first: ObsRef) -> Result<(), ReplayError> {
        self.check_frame(first)?;
        if self.open && self.head > self.tail {
            let p = self.pos(self.head - 1);
            self.flags[p] |= LAST;
        }
        let p = self.advance();
        self.write_frame(p, first);
        let ad = self.cfg.action_dim;
        self.action[p * ad..(p + 1) * ad].fill(0.0);
        self.reward[p] = 0.0;
        self.discount[p] = 1.0;
        self.flags[p] = FIRST;
        self.firsts += 1;
        self.open = true;
        Ok(())
    }

    /// Records one step of the open episode: the `action` taken, the raw `reward`, the env
    /// `discount` (1 for a non-terminal step, including a time-limit end; 0 for a true
    /// terminal), the observation `next` that followed, and whether the episode ended
    /// (`last`). Checks everything before changing the buffer.
    pub fn push(
        &mut self,
        action: &[f32],
        reward: f32,
        discount: f32,
        next: ObsRef,
        last: bool,
    ) -> Result<(), ReplayError> {
        if !self.open {
            return Err(ReplayError::NoOpenEpisode);
        }
        if action.len() != self.cfg.action_dim {
            return Err(ReplayError::ActionLen {
                expected: self.cfg.action_dim,
                got: action.len(),
            });
        }
        for (what, value) in [("reward", reward), ("discount", discount)] {
            if !value.is_finite() {
                return Err(ReplayError::NonFinite { what, value });
            }
        }
        self.check_frame(next)?;
        let p = self.advance();
        self.write_frame(p, next);
        let ad = self.cfg.action_dim;
        self.action[p * ad..(p + 1) * ad].copy_from_slice(action);
        self.reward[p] = reward;
        self.discount[p] = discount;
        self.flags[p] = if last { LAST } else { 0 };
        self.open = !last;
        Ok(())
    }

    /// `Some(k)`, the steps in its n-step window, when transition `s` is available.
    fn window(&self, s: u64) -> Option<usize> {
        if s < self.tail || s + 1 >= self.head || self.flag(s + 1, FIRST) {
            return None;
        }
        // The observation stack must reach its episode start or stay inside the ring.
        let mut g = s;
        for _ in 1..self.cfg.frame_stack {
            if self.flag(g, FIRST) {
                break;
            }
            if g == self.tail {
                return None;
            }
            g -= 1;
        }
        for k in 1..=self.cfg.n_step {
            let t = s + k as u64;
            if t >= self.head {
                return None;
            }
            if k == self.cfg.n_step || self.flag(t, LAST) {
                return Some(k);
            }
        }
        unreachable!("n_step >= 1")
    }

    /// Transitions available for sampling (see the module docs); at most `capacity`.
    pub fn len(&self) -> usize {
        if self.head - self.tail < 2 {
            return 0;
        }
        let (tail, head) = (self.tail, self.head);
        // Candidates s in [tail, head - 1) whose next slot continues the episode.
        let firsts_after_tail = self.firsts - u64::from(self.flag(tail, FIRST));
        let mut n = (head - 1 - tail) - firsts_after_tail;
        // Only the first frame_stack - 1 and last n_step candidates can fail otherwise.
        let lo_end = (tail + self.cfg.frame_stack as u64 - 1).min(head - 1);
        let hi_start = head
            .saturating_sub(self.cfg.n_step as u64)
            .max(lo_end)
            .max(tail);
        for s in (tail..lo_end).chain(hi_start..head - 1) {
            if !self.flag(s + 1, FIRST) && self.window(s).is_none() {
                n -= 1;
            }
        }
        n as usize
    }

    /// No transition is available.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The configured capacity in transitions.
    pub fn capacity(&self) -> usize {
        self.cfg.capacity
    }

    /// Ids of all available transitions, oldest first.
    pub fn ids(&self) -> impl Iterator<Item = u64> + '_ {
        (self.tail..self.head.saturating_sub(1)).filter(|&s| self.window(s).is_some())
    }

    /// Whether transition `id` is available.
    pub fn contains(&self, id: u64) -> bool {
        self.window(id).is_some()
    }

    /// Copies the stack of `frame_stack` frames ending at slot `g` into `dst`, oldest first,
    /// repeating the episode's first frame where the episode is younger than the stack.
    fn copy_stack<T: Copy>(&self, frames: &[T], g: u64, dst: &mut [T]) {
        let fs = self.cfg.frame_stack;
        let fl = self.frame_len;
        let mut back = 0;
        while back + 1 < fs && !self.flag(g - back as u64, FIRST) {
            back += 1;
        }
        for (i, chunk) in dst.chunks_exact_mut(fl).enumerate() {
            let p = self.pos(g - (fs - 1 - i).min(back) as u64);
            chunk.copy_from_slice(&frames[p * fl..(p + 1) * fl]);
        }
    }

    /// Writes transition `s` with window `k` into row `row` of `out` (already checked).
    fn write_row(&self, s: u64, k: usize, out: &mut Batch, row: usize) {
        let ol = self.cfg.obs_len();
        let obs = row * ol..(row + 1) * ol;
        let next = s + k as u64;
        match (&self.frames, &mut out.obs, &mut out.next_obs) {
            (Obs::Pixels(f), Obs::Pixels(o), Obs::Pixels(no)) => {
                self.copy_stack(f, s, &mut o[obs.clone()]);
                self.copy_stack(f, next, &mut no[obs]);
            }
            (Obs::State(f), Obs::State(o), Obs::State(no)) => {
                self.copy_stack(f, s, &mut o[obs.clone()]);
                self.copy_stack(f, next, &mut no[obs]);
            }
            _ => unreachable!("batch kind checked by Batch::check"),
        }
        let ad = self.cfg.action_dim;
        let p = self.pos(s + 1);
        out.action[row * ad..(row + 1) * ad].copy_from_slice(&self.action[p * ad..(p + 1) * ad]);
        let mut ret = 0.0f32;
        let mut disc = 1.0f32;
        for j in 1..=k as u64 {
            let p = self.pos(s + j);
            ret += disc * self.reward[p];
            disc *= self.cfg.gamma * self.discount[p];
        }
        out.reward[row] = ret;
        out.discount[row] = disc;
        out.ids[row] = s;
    }

    /// Fills all `out.size` rows with transitions drawn uniformly (with replacement) from the
    /// available ones, using `rng`. Allocation-free.
    pub fn sample(&self, rng: &mut impl rand::Rng, out: &mut Batch) -> Result<(), ReplayError> {
        out.check(&self.cfg)?;
        if self.is_empty() {
            return Err(ReplayError::Empty);
        }
        // Rejection sampling over the candidate range is exactly uniform over the available
        // transitions; unavailable ones are about one per episode plus a few at the edges.
        let candidates = self.head - 1 - self.tail;
        for row in 0..out.size {
            loop {
                let s = self.tail + rng.random_range(0..candidates);
                if let Some(k) = self.window(s) {
                    self.write_row(s, k, out, row);
                    break;
                }
            }
        }
        Ok(())
    }

    /// Writes transition `id` into row `row` of `out`.
    pub fn fetch(&self, id: u64, out: &mut Batch, row: usize) -> Result<(), ReplayError> {
        out.check(&self.cfg)?;
        if row >= out.size {
            return Err(ReplayError::RowOutOfRange {
                row,
                size: out.size,
            });
        }
        let k = self.window(id).ok_or(ReplayError::NotAvailable { id })?;
        self.write_row(id, k, out, row);
        Ok(())
    }

    /// Fills rows `0..ids.len()` of `out` with the given transitions.
    pub fn sample_ids(&self, ids: &[u64], out: &mut Batch) -> Result<(), ReplayError> {
        for (row, &id) in ids.iter().enumerate() {
            self.fetch(id, out, row)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_buffer_size_is_about_12_gb() {
        let cfg = ReplayConfig::pixels(1_000_000, 64, 64, 1);
        let b = ReplayBuffer::bytes_needed(&cfg);
        assert!((12_288_000_000..12_350_000_000).contains(&b), "{b}");
    }

    #[test]
    fn config_roundtrips_through_serde() {
        let cfg = ReplayConfig::pixels(1000, 64, 64, 1);
        let text = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<ReplayConfig>(&text).unwrap(), cfg);
    }
}
