//! Tests of the frame-deduplicated replay buffer against a naive reference that stores every
//! transition's stacked observation and next observation explicitly.

use ddpg_pixels::replay::{
    Batch, Obs, ObsRef, ObsSpec, ReplayBuffer, ReplayConfig, ReplayError, ReplayRng,
};
use proptest::prelude::*;
use rand::SeedableRng;
use std::collections::BTreeMap;

/// How an episode ends.
#[derive(Debug, Clone, Copy, PartialEq)]
enum End {
    /// Time limit: `last = true`, discount 1.
    TimeLimit,
    /// True terminal: `last = true`, discount 0.
    Terminal,
    /// Never closed: the next `start_episode` truncates it (or it stays open at the end).
    Abandoned,
}

/// One transition as the agent saw it, stored naively.
#[derive(Debug, Clone)]
struct RefTransition {
    /// Global slot of the observation (the buffer's transition id).
    id: u64,
    /// Oldest slot the observation stack needs.
    oldest_needed: u64,
    obs: Vec<f32>,
    action: Vec<f32>,
    /// Filled in once the n-step window is complete.
    done: Option<Done>,
}

#[derive(Debug, Clone)]
struct Done {
    next_obs: Vec<f32>,
    reward: f32,
    discount: f32,
}

/// The naive reference: keeps each episode's frames and stacks them like the env wrapper
/// (at reset the stack is filled with copies of the first frame, oldest first).
struct Reference {
    cfg: ReplayConfig,
    /// Frames of the current episode, as f32 (pixels converted).
    frames: Vec<Vec<f32>>,
    /// (reward, discount) of each step of the current episode.
    steps: Vec<(f32, f32)>,
    /// Global slot of the current episode's first frame.
    episode_first: u64,
    /// Transitions of the current episode, by step.
    current: Vec<RefTransition>,
    /// All transitions ever, by id.
    all: BTreeMap<u64, RefTransition>,
    /// Slots written.
    head: u64,
}

impl Reference {
    fn new(cfg: ReplayConfig) -> Self {
        Reference {
            cfg,
            frames: Vec::new(),
            steps: Vec::new(),
            episode_first: 0,
            current: Vec::new(),
            all: BTreeMap::new(),
            head: 0,
        }
    }

    fn stack(&self, t: usize) -> Vec<f32> {
        let fs = self.cfg.frame_stack;
        (0..fs)
            .flat_map(|i| {
                let back = fs - 1 - i;
                self.frames[t.saturating_sub(back)].iter().copied()
            })
            .collect()
    }

    /// n-step target for the transition at step `t` over `k` steps.
    fn target(&self, t: usize, k: usize) -> Done {
        let gamma = self.cfg.gamma as f64;
        let mut reward = 0.0f64;
        let mut env_discount = 1.0f64;
        for j in 0..k {
            let (r, d) = self.steps[t + j];
            reward += gamma.powi(j as i32) * env_discount * r as f64;
            env_discount *= d as f64;
        }
        Done {
            next_obs: self.stack(t + k),
            reward: reward as f32,
            discount: (gamma.powi(k as i32) * env_discount) as f32,
        }
    }

    fn close_episode(&mut self) {
        let steps = self.steps.len();
        for t in 0..self.current.len() {
            if self.current[t].done.is_none() {
                let done = self.target(t, steps - t);
                self.current[t].done = Some(done);
            }
        }
        for tr in self.current.drain(..) {
            self.all.insert(tr.id, tr);
        }
    }

    fn start_episode(&mut self, first: Vec<f32>) {
        self.close_episode();
        self.frames = vec![first];
        self.steps.clear();
        self.episode_first = self.head;
        self.head += 1;
    }

    fn push(&mut self, action: &[f32], reward: f32, discount: f32, next: Vec<f32>, last: bool) {
        let t = self.frames.len() - 1;
        let id = self.episode_first + t as u64;
        let tr = RefTransition {
            id,
            oldest_needed: id - t.min(self.cfg.frame_stack - 1) as u64,
            obs: self.stack(t),
            action: action.to_vec(),
            done: None,
        };
        self.current.push(tr);
        self.frames.push(next);
        self.steps.push((reward, discount));
        self.head += 1;
        // The transition n steps back now has its full window.
        let n = self.cfg.n_step;
        if self.steps.len() >= n {
            let t0 = self.steps.len() - n;
            if self.current[t0].done.is_none() {
                let done = self.target(t0, n);
                self.current[t0].done = Some(done);
            }
        }
        if last {
            self.close_episode();
        }
    }

    /// Transitions the ring must hold: complete windows whose oldest frame is still stored.
    fn expected(&self) -> Vec<&RefTransition> {
        let oldest = self.head.saturating_sub(self.cfg.capacity as u64 + 1);
        self.all
            .values()
            .chain(self.current.iter())
            .filter(|t| t.done.is_some() && t.oldest_needed >= oldest)
            .collect()
    }
}

fn obs_row(cfg: &ReplayConfig, batch: &Batch, row: usize, next: bool) -> Vec<f32> {
    let ol = cfg.obs_len();
    let range = row * ol..(row + 1) * ol;
    let obs = if next { &batch.next_obs } else { &batch.obs };
    match (cfg.obs, obs) {
        (ObsSpec::Pixels { .. }, Obs::Pixels(o)) => o[range].iter().map(|&x| x as f32).collect(),
        (ObsSpec::State { .. }, Obs::State(o)) => o[range].to_vec(),
        _ => panic!("batch of another kind than the buffer"),
    }
}

/// The bytes of a pixel batch's observations.
fn px(obs: &Obs) -> &[u8] {
    obs.pixels().expect("a pixel batch")
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= 1e-5 * (1.0 + a.abs().max(b.abs()))
}

/// Drives a buffer and the reference with the same data.
struct Sim {
    cfg: ReplayConfig,
    buf: ReplayBuffer,
    reference: Reference,
    slot: u64,
    episode: u64,
}

impl Sim {
    fn new(cfg: ReplayConfig) -> Self {
        Sim {
            buf: ReplayBuffer::new(cfg.clone()).unwrap(),
            reference: Reference::new(cfg.clone()),
            cfg,
            slot: 0,
            episode: 0,
        }
    }

    /// A frame unique to its slot, tagged with its episode.
    fn frame(&self) -> (Vec<u8>, Vec<f32>) {
        let len = self.cfg.obs.numel();
        let bytes: Vec<u8> = (0..len)
            .map(|i| match i {
                0 => self.slot as u8,
                1 => (self.slot >> 8) as u8,
                2 => self.episode as u8,
                _ => (self.slot as usize * 31 + i * 7) as u8,
            })
            .collect();
        let floats = bytes.iter().map(|&b| b as f32).collect();
        (bytes, floats)
    }

    fn start(&mut self) {
        self.episode += 1;
        let (bytes, floats) = self.frame();
        match self.cfg.obs {
            ObsSpec::Pixels { .. } => self.buf.start_episode(ObsRef::Pixels(&bytes)).unwrap(),
            ObsSpec::State { .. } => self.buf.start_episode(ObsRef::State(&floats)).unwrap(),
        }
        self.reference.start_episode(floats);
        self.slot += 1;
    }

    fn step(&mut self, reward: f32, discount: f32, last: bool) {
        let action: Vec<f32> = (0..self.cfg.action_dim)
            .map(|i| self.slot as f32 * 0.5 + i as f32)
            .collect();
        let (bytes, floats) = self.frame();
        match self.cfg.obs {
            ObsSpec::Pixels { .. } => self
                .buf
                .push(&action, reward, discount, ObsRef::Pixels(&bytes), last)
                .unwrap(),
            ObsSpec::State { .. } => self
                .buf
                .push(&action, reward, discount, ObsRef::State(&floats), last)
                .unwrap(),
        }
        self.reference.push(&action, reward, discount, floats, last);
        self.slot += 1;
    }

    fn episode(&mut self, len: usize, end: End) {
        self.start();
        for t in 0..len {
            let last_step = t + 1 == len;
            let last = last_step && end != End::Abandoned;
            let discount = if last_step && end == End::Terminal {
                0.0
            } else if t % 3 == 1 {
                0.9 // a non-binary env discount exercises the product
            } else {
                1.0
            };
            self.step(self.slot as f32 * 0.25 - 3.0, discount, last);
        }
    }

    /// Everything the buffer exposes agrees with the reference.
    fn check(&self) -> Result<(), TestCaseError> {
        let expected = self.reference.expected();
        let ids: Vec<u64> = self.buf.ids().collect();
        let want: Vec<u64> = expected.iter().map(|t| t.id).collect();
        prop_assert_eq!(&ids, &want);
        prop_assert_eq!(self.buf.len(), want.len());
        prop_assert!(self.buf.len() <= self.cfg.capacity);
        let mut batch = Batch::new(&self.cfg, 1);
        for tr in expected {
            self.buf.fetch(tr.id, &mut batch, 0).unwrap();
            let done = tr.done.as_ref().unwrap();
            prop_assert_eq!(batch.ids[0], tr.id);
            prop_assert_eq!(obs_row(&self.cfg, &batch, 0, false), tr.obs.clone());
            prop_assert_eq!(obs_row(&self.cfg, &batch, 0, true), done.next_obs.clone());
            prop_assert_eq!(&batch.action, &tr.action);
            prop_assert!(
                close(batch.reward[0], done.reward),
                "reward {} vs {}",
                batch.reward[0],
                done.reward
            );
            prop_assert!(
                close(batch.discount[0], done.discount),
                "discount {} vs {}",
                batch.discount[0],
                done.discount
            );
        }
        Ok(())
    }
}

fn end_strategy() -> impl Strategy<Value = End> {
    prop_oneof![
        3 => Just(End::TimeLimit),
        2 => Just(End::Terminal),
        1 => Just(End::Abandoned)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Random episode lengths, capacities and wrap-arounds: every transition the buffer holds
    /// equals the naive reference, the set held is exactly the one expected, and samples are
    /// held transitions.
    #[test]
    fn matches_naive_reference(
        capacity in 1usize..40,
        pixels in any::<bool>(),
        frame_stack in 1usize..5,
        n_step in 1usize..5,
        action_dim in 1usize..3,
        gamma in 0.5f32..1.0,
        episodes in prop::collection::vec((0usize..14, end_strategy()), 1..12),
        seed in any::<u64>(),
    ) {
        let obs = if pixels {
            ObsSpec::Pixels { channels: 3, height: 2, width: 2 }
        } else {
            ObsSpec::State { dim: 4 }
        };
        let cfg = ReplayConfig { capacity, obs, frame_stack, action_dim, n_step, gamma };
        let mut sim = Sim::new(cfg.clone());
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        for (len, end) in episodes {
            sim.start();
            sim.check()?;
            for t in 0..len {
                let last_step = t + 1 == len;
                let last = last_step && end != End::Abandoned;
                let discount = if last_step && end == End::Terminal { 0.0 } else if t % 3 == 1 { 0.9 } else { 1.0 };
                sim.step(sim.slot as f32 * 0.25 - 3.0, discount, last);
                sim.check()?;
            }
            let mut batch = Batch::new(&cfg, 8);
            match sim.buf.sample(&mut rng, &mut batch) {
                Err(ReplayError::Empty) => prop_assert_eq!(sim.buf.len(), 0),
                Err(e) => return Err(TestCaseError::fail(e.to_string())),
                Ok(()) => {
                    let mut one = Batch::new(&cfg, 8);
                    sim.buf.sample_ids(&batch.ids, &mut one).unwrap();
                    prop_assert_eq!(&one, &batch);
                }
            }
        }
    }
}

fn tiny_pixels(capacity: usize, n_step: usize, gamma: f32) -> ReplayConfig {
    ReplayConfig {
        n_step,
        gamma,
        ..ReplayConfig::pixels(capacity, 1, 1, 1)
    }
}

/// Pushes an episode of 1x1 RGB frames whose bytes are `base + t`; returns the frame values.
fn push_episode(buf: &mut ReplayBuffer, base: u8, rewards: &[f32], discounts: &[f32], last: bool) {
    buf.start_episode(ObsRef::Pixels(&[base; 3])).unwrap();
    for (t, (&r, &d)) in rewards.iter().zip(discounts).enumerate() {
        let f = [base + t as u8 + 1; 3];
        let is_last = last && t + 1 == rewards.len();
        buf.push(&[t as f32], r, d, ObsRef::Pixels(&f), is_last)
            .unwrap();
    }
}

/// Per-frame first byte of a stacked 1x1 RGB observation row.
fn frames_of(obs: &[u8]) -> Vec<u8> {
    obs.chunks(3).map(|c| c[0]).collect()
}

#[test]
fn episode_start_repeats_first_frame() {
    let cfg = tiny_pixels(100, 1, 0.99);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    push_episode(&mut buf, 10, &[0.0; 4], &[1.0; 4], true);
    let mut b = Batch::new(&cfg, 4);
    buf.sample_ids(&[0, 1, 2, 3], &mut b).unwrap();
    let rows: Vec<(Vec<u8>, Vec<u8>)> = (0..4)
        .map(|r| {
            (
                frames_of(&px(&b.obs)[r * 9..(r + 1) * 9]),
                frames_of(&px(&b.next_obs)[r * 9..(r + 1) * 9]),
            )
        })
        .collect();
    assert_eq!(rows[0], (vec![10, 10, 10], vec![10, 10, 11]));
    assert_eq!(rows[1], (vec![10, 10, 11], vec![10, 11, 12]));
    assert_eq!(rows[2], (vec![10, 11, 12], vec![11, 12, 13]));
    assert_eq!(rows[3], (vec![11, 12, 13], vec![12, 13, 14]));
    assert_eq!(b.action, vec![0.0, 1.0, 2.0, 3.0]);
    // The second episode's first stack does not reach into the first episode.
    push_episode(&mut buf, 50, &[0.0; 2], &[1.0; 2], true);
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![0, 1, 2, 3, 5, 6]);
    buf.fetch(5, &mut b, 0).unwrap();
    assert_eq!(frames_of(&px(&b.obs)[..9]), vec![50, 50, 50]);
    assert_eq!(frames_of(&px(&b.next_obs)[..9]), vec![50, 50, 51]);
    assert!(matches!(
        buf.fetch(4, &mut b, 0),
        Err(ReplayError::NotAvailable { id: 4 })
    ));
}

#[test]
fn wrap_around_drops_incomplete_stacks() {
    let cfg = tiny_pixels(5, 1, 0.99);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    push_episode(&mut buf, 0, &[1.0; 20], &[1.0; 20], false);
    // 6 slots hold frames 15..=20; stacks of 3 need two earlier frames of the episode.
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![17, 18, 19]);
    assert_eq!(buf.len(), 3);
    let mut b = Batch::new(&cfg, 1);
    buf.fetch(17, &mut b, 0).unwrap();
    assert_eq!(frames_of(px(&b.obs)), vec![15, 16, 17]);
    assert_eq!(frames_of(px(&b.next_obs)), vec![16, 17, 18]);
    // A new episode overwrites the oldest slots, closing the open one as a truncation;
    // transitions whose stacks lost a frame disappear, and the new episode's stacks repeat
    // its own first frame.
    buf.start_episode(ObsRef::Pixels(&[100; 3])).unwrap();
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![18, 19]);
    buf.push(&[0.0], 1.0, 1.0, ObsRef::Pixels(&[101; 3]), false)
        .unwrap();
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![19, 21]);
    buf.fetch(19, &mut b, 0).unwrap();
    assert_eq!(frames_of(px(&b.obs)), vec![17, 18, 19]);
    assert_eq!(frames_of(px(&b.next_obs)), vec![18, 19, 20]);
    buf.push(&[0.0], 1.0, 1.0, ObsRef::Pixels(&[102; 3]), true)
        .unwrap();
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![21, 22]);
    assert!(!buf.contains(19));
    buf.fetch(22, &mut b, 0).unwrap();
    assert_eq!(frames_of(px(&b.obs)), vec![100, 100, 101]);
    assert_eq!(frames_of(px(&b.next_obs)), vec![100, 101, 102]);
    // Capacity is a hard bound.
    for i in 0..50u8 {
        push_episode(&mut buf, i, &[1.0; 3], &[1.0; 3], true);
        assert!(buf.len() <= 5);
    }
}

#[test]
fn n_step_truncates_at_time_limit() {
    let gamma = 0.9f32;
    let cfg = tiny_pixels(100, 3, gamma);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    push_episode(&mut buf, 0, &[1.0, 2.0, 3.0, 4.0], &[1.0; 4], true);
    push_episode(&mut buf, 50, &[100.0; 4], &[1.0; 4], false);
    let mut b = Batch::new(&cfg, 4);
    buf.sample_ids(&[0, 1, 2, 3], &mut b).unwrap();
    let full = |r: [f32; 3]| r[0] + gamma * r[1] + gamma * gamma * r[2];
    assert!(close(b.reward[0], full([1.0, 2.0, 3.0])));
    assert!(close(b.reward[1], full([2.0, 3.0, 4.0])));
    assert!(close(b.reward[2], 3.0 + gamma * 4.0), "{}", b.reward[2]);
    assert!(close(b.reward[3], 4.0));
    assert!(close(b.discount[0], gamma.powi(3)));
    assert!(close(b.discount[1], gamma.powi(3)));
    assert!(close(b.discount[2], gamma.powi(2)));
    assert!(close(b.discount[3], gamma));
    // The truncated windows bootstrap from the episode's final observation.
    assert_eq!(frames_of(&px(&b.next_obs)[2 * 9..3 * 9]), vec![2, 3, 4]);
    assert_eq!(frames_of(&px(&b.next_obs)[3 * 9..4 * 9]), vec![2, 3, 4]);
    assert_eq!(frames_of(&px(&b.next_obs)[..9]), vec![1, 2, 3]);
    // The open second episode (slots 5..=9) has only its first two windows complete.
    assert_eq!(buf.ids().collect::<Vec<_>>(), vec![0, 1, 2, 3, 5, 6]);
    assert!(!buf.contains(4));
}

#[test]
fn terminal_zeroes_the_bootstrap() {
    let gamma = 0.9f32;
    let cfg = tiny_pixels(100, 3, gamma);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    push_episode(&mut buf, 0, &[1.0, 2.0, 5.0], &[1.0, 1.0, 0.0], true);
    let mut b = Batch::new(&cfg, 3);
    buf.sample_ids(&[0, 1, 2], &mut b).unwrap();
    assert!(close(b.reward[0], 1.0 + gamma * 2.0 + gamma * gamma * 5.0));
    assert!(close(b.reward[1], 2.0 + gamma * 5.0));
    assert!(close(b.reward[2], 5.0));
    assert_eq!(b.discount, vec![0.0, 0.0, 0.0]);
    // One-step: only the terminal step has discount 0.
    let cfg1 = tiny_pixels(100, 1, gamma);
    let mut buf1 = ReplayBuffer::new(cfg1.clone()).unwrap();
    push_episode(&mut buf1, 0, &[1.0, 2.0, 5.0], &[1.0, 1.0, 0.0], true);
    let mut b1 = Batch::new(&cfg1, 3);
    buf1.sample_ids(&[0, 1, 2], &mut b1).unwrap();
    assert_eq!(b1.reward, vec![1.0, 2.0, 5.0]);
    assert_eq!(b1.discount, vec![gamma, gamma, 0.0]);
}

#[test]
fn state_observations_use_the_same_interface() {
    let cfg = ReplayConfig::state(10, 2, 1);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    buf.start_episode(ObsRef::State(&[0.0, 0.5])).unwrap();
    buf.push(&[0.3], 1.0, 1.0, ObsRef::State(&[1.0, 1.5]), false)
        .unwrap();
    buf.push(&[-0.3], 2.0, 0.0, ObsRef::State(&[2.0, 2.5]), true)
        .unwrap();
    let mut b = Batch::new(&cfg, 2);
    assert!(b.obs.pixels().is_none());
    buf.sample_ids(&[0, 1], &mut b).unwrap();
    assert_eq!(b.obs, Obs::State(vec![0.0, 0.5, 1.0, 1.5]));
    assert_eq!(b.next_obs, Obs::State(vec![1.0, 1.5, 2.0, 2.5]));
    assert_eq!(b.action, vec![0.3, -0.3]);
    assert_eq!(b.reward, vec![1.0, 2.0]);
    assert_eq!(b.discount, vec![0.99, 0.0]);
}

#[test]
fn bad_input_is_an_error_and_changes_nothing() {
    let cfg = tiny_pixels(10, 1, 0.99);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    let f = ObsRef::Pixels(&[1, 2, 3]);
    assert!(matches!(
        buf.push(&[0.0], 0.0, 1.0, f, false),
        Err(ReplayError::NoOpenEpisode)
    ));
    buf.start_episode(f).unwrap();
    let errs = [
        buf.push(&[0.0, 1.0], 0.0, 1.0, f, false).unwrap_err(),
        buf.push(&[0.0], 0.0, 1.0, ObsRef::Pixels(&[1, 2]), false)
            .unwrap_err(),
        buf.push(&[0.0], 0.0, 1.0, ObsRef::State(&[1.0, 2.0, 3.0]), false)
            .unwrap_err(),
        buf.push(&[0.0], f32::NAN, 1.0, f, false).unwrap_err(),
        buf.start_episode(ObsRef::Pixels(&[0; 4])).unwrap_err(),
    ];
    assert!(matches!(
        errs[0],
        ReplayError::ActionLen {
            expected: 1,
            got: 2
        }
    ));
    assert!(matches!(
        errs[1],
        ReplayError::FrameMismatch { got_len: 2, .. }
    ));
    assert!(matches!(
        errs[2],
        ReplayError::FrameMismatch {
            got_kind: "state",
            ..
        }
    ));
    assert!(matches!(
        errs[3],
        ReplayError::NonFinite { what: "reward", .. }
    ));
    assert!(errs[1].to_string().contains("3 elements"), "{}", errs[1]);
    assert_eq!(buf.total_slots_written(), 1);
    assert!(buf.is_empty());
    let mut b = Batch::new(&cfg, 4);
    let mut rng = ReplayRng::new(0);
    assert!(matches!(
        buf.sample(&mut rng, &mut b),
        Err(ReplayError::Empty)
    ));
    buf.push(&[0.0], 0.0, 1.0, f, true).unwrap();
    let mut wrong = Batch::new(&ReplayConfig::state(10, 3, 1), 4);
    assert!(matches!(
        buf.sample(&mut rng, &mut wrong),
        Err(ReplayError::BatchMismatch { .. })
    ));
    assert!(matches!(
        buf.fetch(0, &mut b, 4),
        Err(ReplayError::RowOutOfRange { row: 4, size: 4 })
    ));
    buf.sample(&mut rng, &mut b).unwrap();
    assert_eq!(b.ids, vec![0; 4]);
    assert!(matches!(
        ReplayBuffer::new(ReplayConfig { n_step: 0, ..cfg }),
        Err(ReplayError::InvalidConfig(_))
    ));
}

#[test]
fn sampling_is_uniform_and_skips_unavailable() {
    let cfg = tiny_pixels(1000, 2, 0.99);
    let mut buf = ReplayBuffer::new(cfg.clone()).unwrap();
    // Episodes of 2 steps: slots 3e, 3e+1, 3e+2; transitions 3e and 3e+1 are available.
    for e in 0..10u8 {
        push_episode(&mut buf, e * 3, &[1.0, 1.0], &[1.0, 1.0], true);
    }
    assert_eq!(buf.len(), 20);
    let mut rng = ReplayRng::new(42);
    let mut b = Batch::new(&cfg, 256);
    let mut counts = BTreeMap::new();
    for _ in 0..400 {
        buf.sample(&mut rng, &mut b).unwrap();
        for &id in &b.ids {
            *counts.entry(id).or_insert(0u32) += 1;
        }
    }
    assert_eq!(counts.len(), 20);
    let expected = 400.0 * 256.0 / 20.0;
    for (&id, &c) in &counts {
        assert!(id % 3 != 2, "unavailable transition {id} sampled");
        assert!((c as f64 - expected).abs() < 0.05 * expected, "{counts:?}");
    }
}

#[test]
fn memory_check_refuses_with_a_suggestion() {
    let cfg = ReplayConfig::pixels(1_000_000, 64, 64, 1);
    let needed = ReplayBuffer::bytes_needed(&cfg);
    assert!(ReplayBuffer::check_memory(&cfg, needed).is_ok());
    let available = 8_000_000_000;
    let err = ReplayBuffer::check_memory(&cfg, available).unwrap_err();
    let ReplayError::InsufficientMemory {
        suggested_capacity, ..
    } = err
    else {
        panic!("{err}")
    };
    assert!((500_000..650_000).contains(&suggested_capacity));
    let fits = ReplayConfig {
        capacity: suggested_capacity,
        ..cfg.clone()
    };
    assert!(ReplayBuffer::bytes_needed(&fits) <= available);
    let msg = err.to_string();
    assert!(msg.contains("12.3"), "{msg}");
    assert!(
        msg.contains(&format!("at most {suggested_capacity}")),
        "{msg}"
    );
    // Far more than any machine has: refused by `new` before allocating.
    let huge = ReplayConfig::pixels(1 << 31, 64, 64, 1);
    assert!(matches!(
        ReplayBuffer::new(huge),
        Err(ReplayError::InsufficientMemory { .. })
    ));
}

fn filled_buffer(cfg: &ReplayConfig) -> ReplayBuffer {
    let mut sim = Sim::new(cfg.clone());
    for (i, len) in [7usize, 3, 12, 1, 9, 30, 4].into_iter().enumerate() {
        let end = [End::TimeLimit, End::Terminal, End::Abandoned][i % 3];
        sim.episode(len, end);
    }
    sim.start(); // leave an episode open
    sim.step(0.5, 1.0, false);
    sim.buf
}

#[test]
fn save_load_resumes_identically() {
    let dir = tempfile::tempdir().unwrap();
    for cfg in [
        ReplayConfig {
            n_step: 3,
            ..ReplayConfig::pixels(40, 4, 3, 2)
        },
        ReplayConfig::state(500, 5, 1),
    ] {
        let path = dir.path().join("replay.bin");
        let mut buf = filled_buffer(&cfg);
        let mut rng = ReplayRng::new(9);
        let mut b = Batch::new(&cfg, 64);
        buf.sample(&mut rng, &mut b).unwrap();
        buf.save_with_rng(&path, Some(&rng)).unwrap();
        let (mut loaded, loaded_rng) = ReplayBuffer::load_with_rng(&path).unwrap();
        let mut loaded_rng = loaded_rng.unwrap();
        assert_eq!(loaded.config(), &cfg);
        assert_eq!(loaded.len(), buf.len());
        assert_eq!(
            loaded.ids().collect::<Vec<_>>(),
            buf.ids().collect::<Vec<_>>()
        );
        let mut b2 = Batch::new(&cfg, 64);
        for _ in 0..3 {
            buf.sample(&mut rng, &mut b).unwrap();
            loaded.sample(&mut loaded_rng, &mut b2).unwrap();
            assert_eq!(b, b2);
        }
        // Both continue the open episode identically.
        let frame = vec![7u8; cfg.obs.numel()];
        let framef = vec![7.0f32; cfg.obs.numel()];
        let action = vec![0.1; cfg.action_dim];
        for x in [&mut buf, &mut loaded] {
            let f = match cfg.obs {
                ObsSpec::Pixels { .. } => ObsRef::Pixels(&frame),
                ObsSpec::State { .. } => ObsRef::State(&framef),
            };
            x.push(&action, 1.0, 1.0, f, true).unwrap();
        }
        buf.sample(&mut rng, &mut b).unwrap();
        loaded.sample(&mut loaded_rng, &mut b2).unwrap();
        assert_eq!(b, b2);
        // Plain save: no rng stored; saving again replaces the file atomically.
        buf.save(&path).unwrap();
        let (again, none) = ReplayBuffer::load_with_rng(&path).unwrap();
        assert!(none.is_none());
        assert_eq!(again.len(), buf.len());
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(leftovers, vec![std::ffi::OsString::from("replay.bin")]);
    }
}

/// Each size field of the header (after the magic and the version: capacity at byte 12, the
/// kind at 20, then channels, height, width, frame_stack, action_dim and n_step as u64s from
/// byte 21) set to huge values is a corrupt file, named as such, not an overflow or an
/// allocation of what it claims.
#[test]
fn huge_header_sizes_are_corrupt_files() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = ReplayConfig::pixels(30, 4, 4, 1);
    let path = dir.path().join("r.bin");
    filled_buffer(&cfg).save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(ReplayBuffer::load(&path).is_ok());
    let bad = dir.path().join("bad.bin");
    let fields = [
        ("capacity", 12),
        ("channels", 21),
        ("height", 29),
        ("width", 37),
        ("frame_stack", 45),
        ("action_dim", 53),
        ("n_step", 61),
    ];
    for (name, at) in fields {
        // Past the 2^40 any field may hold, at it, and the largest values whose products with
        // the other sizes overflow.
        for v in [
            u64::MAX,
            1u64 << 40,
            (1u64 << 40) - 1,
            1u64 << 33,
            1u64 << 21,
        ] {
            let mut b = bytes.clone();
            b[at..at + 8].copy_from_slice(&v.to_le_bytes());
            std::fs::write(&bad, &b).unwrap();
            match ReplayBuffer::load(&bad) {
                Err(ReplayError::Corrupt { reason, .. }) => {
                    assert!(!reason.is_empty(), "{name} = {v}")
                }
                Err(ReplayError::Truncated { .. }) => {}
                other => panic!("{name} = {v}: {:?}", other.map(|b| b.len())),
            }
        }
    }
    // Several fields large at once: channels x height x width overflows 64 bits (2^80, or
    // 2^120), or fits in 64 bits but not in any address space (2^63).
    for (fields, v) in [
        (&[21, 29][..], 1u64 << 40),
        (&[21, 29, 37], 1 << 40),
        (&[21, 29, 37], 1 << 21),
    ] {
        let mut b = bytes.clone();
        for &at in fields {
            b[at..at + 8].copy_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&bad, &b).unwrap();
        let err = ReplayBuffer::load(&bad).unwrap_err();
        assert!(
            matches!(err, ReplayError::Corrupt { .. }),
            "{fields:?} = {v}: {err}"
        );
        assert!(err.to_string().contains("too large"), "{err}");
    }
}

#[test]
fn truncated_foreign_and_corrupt_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = ReplayConfig::pixels(30, 4, 4, 1);
    let buf = filled_buffer(&cfg);
    let path = dir.path().join("r.bin");
    buf.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let bad = dir.path().join("bad.bin");
    for cut in [3, 8, 20, 150, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&bad, &bytes[..cut]).unwrap();
        let err = ReplayBuffer::load(&bad).unwrap_err();
        assert!(
            matches!(err, ReplayError::Truncated { .. }),
            "cut {cut}: {err}"
        );
        assert!(err.to_string().contains("truncated"), "{err}");
    }
    for foreign in [&b""[..], b"{\"not\": \"replay\"}", b"DDPGRPL"] {
        std::fs::write(&bad, foreign).unwrap();
        let err = ReplayBuffer::load(&bad).unwrap_err();
        let ok = match foreign.len() {
            7 => matches!(err, ReplayError::Truncated { .. }),
            _ => matches!(err, ReplayError::NotReplayFile { .. }),
        };
        assert!(ok, "{foreign:?}: {err}");
    }
    let mut v2 = bytes.clone();
    v2[8] = 2;
    std::fs::write(&bad, &v2).unwrap();
    assert!(matches!(
        ReplayBuffer::load(&bad),
        Err(ReplayError::UnsupportedVersion { found: 2, .. })
    ));
    let mut extra = bytes.clone();
    extra.push(0);
    std::fs::write(&bad, &extra).unwrap();
    assert!(matches!(
        ReplayBuffer::load(&bad),
        Err(ReplayError::Corrupt { .. })
    ));
    // A flag byte (first array, right after the 131-byte header) outside the known bits.
    let mut flags = bytes.clone();
    flags[131] = 0xff;
    std::fs::write(&bad, &flags).unwrap();
    assert!(matches!(
        ReplayBuffer::load(&bad),
        Err(ReplayError::Corrupt { .. })
    ));
    let err = ReplayBuffer::load(&dir.path().join("missing.bin")).unwrap_err();
    assert!(matches!(err, ReplayError::Io { .. }), "{err}");
    // A save that cannot complete leaves the existing target alone and no temporary file.
    let target = dir.path().join("occupied");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep"), b"x").unwrap();
    assert!(matches!(buf.save(&target), Err(ReplayError::Io { .. })));
    assert!(target.join("keep").exists());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.contains("tmp"))
        .collect();
    assert!(names.is_empty(), "{names:?}");
    // The original file is still good.
    assert_eq!(ReplayBuffer::load(&path).unwrap().len(), buf.len());
}
