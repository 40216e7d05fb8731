//! The agent's own random number generator (small, seedable, saveable) and the exploration
//! noise processes.
//!
//! All randomness of the agent (initial weights, exploration, warm-up actions, augmentation
//! shifts, target smoothing noise) comes from one [`AgentRng`], so a seed fixes a run and a
//! checkpoint resumes it exactly.

/// xoshiro256++ (Blackman and Vigna), seeded through SplitMix64.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AgentRng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl AgentRng {
    /// A generator seeded from `seed`.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let s = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        AgentRng { s }
    }

    /// The raw state (for checkpoints).
    pub fn state(&self) -> [u64; 4] {
        self.s
    }

    /// Restores a raw state; an all-zero state (invalid for xoshiro) is rejected.
    pub fn from_state(s: [u64; 4]) -> Option<Self> {
        if s == [0; 4] {
            None
        } else {
            Some(AgentRng { s })
        }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n) (n > 0; slight modulo bias is irrelevant for n << 2^64).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }

    /// Standard normal (Box-Muller; one draw per call so the state is just `s`).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Ornstein-Uhlenbeck process with mean 0: `x += theta * (-x) * dt + sigma * sqrt(dt) * N(0, 1)`.
#[derive(Clone, Debug, PartialEq)]
pub struct OuNoise {
    /// Current state, one value per action dimension.
    pub x: Vec<f64>,
    theta: f64,
    sigma: f64,
    dt: f64,
}

impl OuNoise {
    /// A process at 0 for `dim` action dimensions.
    pub fn new(dim: usize, theta: f64, sigma: f64, dt: f64) -> Self {
        OuNoise {
            x: vec![0.0; dim],
            theta,
            sigma,
            dt,
        }
    }

    /// Back to 0 (episode start).
    pub fn reset(&mut self) {
        self.x.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Advances one step and returns the new state.
    pub fn sample(&mut self, rng: &mut AgentRng) -> &[f64] {
        let sd = self.sigma * self.dt.sqrt();
        for v in self.x.iter_mut() {
            *v += -self.theta * *v * self.dt + sd * rng.normal();
        }
        &self.x
    }
}

/// Colored Gaussian noise: per action dimension, a sequence of `horizon` values whose power
/// spectrum falls as `1 / f^beta` (`beta` 0: white, 1: pink, 2: red), drawn afresh at every
/// episode start and read one value per agent step. Each value has unit variance, so the
/// exploration std scales it as it scales white noise. With `beta > 0` the noise keeps its sign
/// over many steps, which is what pumps energy into an underactuated system (a pendulum swung
/// up over several swings) where white noise of the same size averages out.
///
/// A sequence is a sum of sinusoids at the frequencies `k / horizon`, `k = 0 ..= horizon / 2`,
/// with amplitudes `max(k, 1)^(-beta / 2)` and independent standard normal cosine and sine
/// weights (one weight at `k = 0` and, for an even horizon, at the Nyquist frequency),
/// normalised so that every step's value has variance 1. An episode longer than `horizon`
/// agent steps draws a new sequence when the current one is used up.
#[derive(Clone, Debug, PartialEq)]
pub struct ColoredNoise {
    beta: f64,
    horizon: usize,
    /// `dim` sequences of `horizon` values, one after the other.
    seq: Vec<f64>,
    /// Index of the next value to read; `horizon` when a new sequence is due.
    pos: usize,
    out: Vec<f64>,
}

impl ColoredNoise {
    /// Noise for `dim` action dimensions, with sequences of `horizon` agent steps (at least 1).
    pub fn new(dim: usize, beta: f64, horizon: usize) -> Self {
        let horizon = horizon.max(1);
        ColoredNoise {
            beta,
            horizon,
            seq: Vec::new(),
            pos: horizon,
            out: vec![0.0; dim],
        }
    }

    /// The sequence length in agent steps.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Sets the sequence length (the episode's length in agent steps); the next value starts a
    /// new sequence.
    pub fn set_horizon(&mut self, horizon: usize) {
        self.horizon = horizon.max(1);
        self.seq.clear();
        self.pos = self.horizon;
    }

    /// Episode start: the next value starts a new sequence.
    pub fn reset(&mut self) {
        self.pos = self.horizon;
    }

    /// The next value of every dimension.
    pub fn sample(&mut self, rng: &mut AgentRng) -> &[f64] {
        let (dim, n) = (self.out.len(), self.horizon);
        if self.pos >= n {
            self.seq.clear();
            for _ in 0..dim {
                self.seq.extend(colored_sequence(self.beta, n, rng));
            }
            self.pos = 0;
        }
        for (d, o) in self.out.iter_mut().enumerate() {
            *o = self.seq[d * n + self.pos];
        }
        self.pos += 1;
        &self.out
    }

    /// The state a checkpoint keeps: the current sequences (empty before the first value)
    /// and the index of the next value.
    pub fn state(&self) -> (&[f64], usize) {
        (&self.seq, self.pos)
    }

    /// Restores [`state`](Self::state) for the same dimension and horizon.
    pub fn restore(&mut self, seq: Vec<f64>, pos: usize) -> Result<(), String> {
        let want = self.out.len() * self.horizon;
        if !(seq.is_empty() || seq.len() == want) {
            return Err(format!(
                "colored noise state holds {} values, expected {want} ({} dimensions x {} steps)",
                seq.len(),
                self.out.len(),
                self.horizon
            ));
        }
        if pos > self.horizon || !seq.iter().all(|v| v.is_finite()) {
            return Err(format!(
                "invalid colored noise state (position {pos} of {})",
                self.horizon
            ));
        }
        self.seq = seq;
        self.pos = if self.seq.is_empty() {
            self.horizon
        } else {
            pos
        };
        Ok(())
    }
}

/// One unit-variance sequence of `n` values with power spectrum `1 / f^beta` (see
/// [`ColoredNoise`]).
pub fn colored_sequence(beta: f64, n: usize, rng: &mut AgentRng) -> Vec<f64> {
    let amp = |k: usize| (k.max(1) as f64).powf(-beta / 2.0);
    let (cos_t, sin_t): (Vec<f64>, Vec<f64>) = (0..n)
        .map(|j| (std::f64::consts::TAU * j as f64 / n as f64).sin_cos())
        .map(|(s, c)| (c, s))
        .unzip();
    // (frequency index, cosine weight, sine weight), already multiplied by the amplitude.
    let mut terms = vec![(0, amp(0) * rng.normal(), 0.0)];
    let mut var = amp(0).powi(2);
    for k in 1..n.div_ceil(2) {
        let a = amp(k);
        terms.push((k, a * rng.normal(), a * rng.normal()));
        var += a * a;
    }
    if n > 1 && n.is_multiple_of(2) {
        let a = amp(n / 2);
        terms.push((n / 2, a * rng.normal(), 0.0));
        var += a * a;
    }
    let norm = var.sqrt().recip();
    (0..n)
        .map(|t| {
            let x: f64 = terms
                .iter()
                .map(|&(k, c, s)| {
                    let j = (k * t) % n;
                    c * cos_t[j] + s * sin_t[j]
                })
                .sum();
            x * norm
        })
        .collect()
}

/// Linear schedule from `start` to `end` over `steps`, constant afterwards.
pub fn linear_schedule(start: f64, end: f64, steps: u64, step: u64) -> f64 {
    if steps == 0 {
        return end;
    }
    let f = (step as f64 / steps as f64).min(1.0);
    start + (end - start) * f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_is_seeded_and_restorable() {
        let mut a = AgentRng::new(7);
        let mut b = AgentRng::new(7);
        let xs: Vec<u64> = (0..10).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..10).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut c = AgentRng::from_state(a.state()).unwrap();
        assert_eq!(a.next_u64(), c.next_u64());
        assert_ne!(AgentRng::new(8).next_u64(), AgentRng::new(7).next_u64());
        assert!(AgentRng::from_state([0; 4]).is_none());
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut r = AgentRng::new(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        let u: Vec<f64> = (0..n).map(|_| r.uniform()).collect();
        assert!(u.iter().all(|v| (0.0..1.0).contains(v)));
    }

    #[test]
    fn ou_is_mean_reverting_with_stationary_std() {
        // Stationary std of the discrete OU with dt = 1: sigma / sqrt(1 - (1 - theta)^2).
        let mut r = AgentRng::new(3);
        let mut ou = OuNoise::new(1, 0.15, 0.2, 1.0);
        let (mut acc, mut lag1, mut prev) = (0.0, 0.0, 0.0);
        let n = 100_000;
        for _ in 0..n {
            let x = ou.sample(&mut r)[0];
            acc += x * x;
            lag1 += x * prev;
            prev = x;
        }
        let std = (acc / n as f64).sqrt();
        let expected = 0.2 / (1.0f64 - 0.85 * 0.85).sqrt();
        assert!(
            (std - expected).abs() / expected < 0.05,
            "std {std} vs {expected}"
        );
        // Mean reversion: x' = (1 - theta) x + noise, so the lag-1 autocorrelation is
        // 1 - theta (white noise would give 0, a random walk 1).
        let rho = lag1 / acc;
        assert!(
            (rho - 0.85).abs() < 0.02,
            "lag-1 autocorrelation {rho} vs 0.85"
        );
        ou.reset();
        assert_eq!(ou.x, vec![0.0]);
    }

    /// Lag-1 autocorrelation and mean square over `count` sequences of `n` values.
    fn moments(beta: f64, n: usize, count: usize, seed: u64) -> (f64, f64) {
        let mut r = AgentRng::new(seed);
        let (mut sq, mut lag1) = (0.0, 0.0);
        for _ in 0..count {
            let x = colored_sequence(beta, n, &mut r);
            assert_eq!(x.len(), n);
            sq += x.iter().map(|v| v * v).sum::<f64>();
            lag1 += x.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        }
        (lag1 / sq, sq / (n * count) as f64)
    }

    #[test]
    fn colored_sequences_have_unit_variance_and_the_correlation_of_their_color() {
        // A sequence's mean square is a weighted sum of chi-squares dominated by its lowest
        // frequencies, so the average needs many sequences (red: about 0.012 of spread here).
        for beta in [0.0, 1.0, 2.0] {
            let (_, ms) = moments(beta, 200, 3000, 11);
            assert!((ms - 1.0).abs() < 0.05, "beta {beta}: mean square {ms}");
        }
        // White noise is uncorrelated from step to step; pink keeps about 0.78 of a step's
        // value over 1000 steps (sum over k of cos(2 pi k / n) / k against sum of 1 / k, with
        // the k = 0 term); red is nearly a random walk.
        let (white, _) = moments(0.0, 1000, 100, 12);
        let (pink, _) = moments(1.0, 1000, 100, 13);
        let (red, _) = moments(2.0, 1000, 100, 14);
        assert!(white.abs() < 0.02, "white lag-1 {white}");
        assert!((0.72..0.84).contains(&pink), "pink lag-1 {pink}");
        assert!(red > 0.99, "red lag-1 {red}");
        // Odd lengths and the shortest ones work too.
        assert_eq!(colored_sequence(1.0, 1, &mut AgentRng::new(1)).len(), 1);
        let (_, ms) = moments(1.0, 125, 2000, 15);
        assert!((ms - 1.0).abs() < 0.05, "n = 125: mean square {ms}");
    }

    #[test]
    fn colored_sequences_have_a_power_law_spectrum() {
        // Periodogram averaged over many sequences, then the least-squares slope of log power
        // against log frequency over k = 1 .. n/2 - 1: it is -beta.
        let n = 256;
        for beta in [0.0, 1.0, 2.0] {
            let mut r = AgentRng::new(21);
            let mut power = vec![0.0; n / 2];
            for _ in 0..200 {
                let x = colored_sequence(beta, n, &mut r);
                for (k, p) in power.iter_mut().enumerate().skip(1) {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (t, v) in x.iter().enumerate() {
                        let a = std::f64::consts::TAU * (k * t) as f64 / n as f64;
                        re += v * a.cos();
                        im += v * a.sin();
                    }
                    *p += re * re + im * im;
                }
            }
            let pts: Vec<(f64, f64)> = (1..n / 2)
                .map(|k| ((k as f64).ln(), power[k].ln()))
                .collect();
            let m = pts.len() as f64;
            let (mx, my) = (
                pts.iter().map(|p| p.0).sum::<f64>() / m,
                pts.iter().map(|p| p.1).sum::<f64>() / m,
            );
            let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
                / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
            assert!((slope + beta).abs() < 0.1, "beta {beta}: slope {slope}");
        }
    }

    #[test]
    fn colored_noise_draws_a_new_sequence_per_episode_and_restores_exactly() {
        let mut r = AgentRng::new(5);
        let mut c = ColoredNoise::new(2, 1.0, 50);
        let first: Vec<Vec<f64>> = (0..30).map(|_| c.sample(&mut r).to_vec()).collect();
        // The two dimensions are different sequences.
        assert!(first.iter().any(|v| v[0] != v[1]));
        // A copy of the state (the checkpoint's) goes on with the same values.
        let (seq, pos) = c.state();
        let mut d = ColoredNoise::new(2, 1.0, 50);
        d.restore(seq.to_vec(), pos).unwrap();
        let mut r2 = r.clone();
        for _ in 0..40 {
            assert_eq!(c.sample(&mut r), d.sample(&mut r2));
        }
        // Same seed, same values; after a reset a new sequence starts.
        let mut r3 = AgentRng::new(5);
        let mut e = ColoredNoise::new(2, 1.0, 50);
        assert_eq!(e.sample(&mut r3), first[0].as_slice());
        e.reset();
        assert_ne!(e.sample(&mut r3), first[1].as_slice());
        assert_eq!(e.state().1, 1);
        // A state of the wrong size is refused.
        assert!(d.restore(vec![0.0; 7], 0).is_err());
        assert!(d.restore(vec![0.0; 100], 51).is_err());
        d.set_horizon(10);
        assert_eq!((d.horizon(), d.state().0.len()), (10, 0));
        assert_eq!(d.sample(&mut r).len(), 2);
    }

    #[test]
    fn schedule_is_linear_then_flat() {
        assert_eq!(linear_schedule(1.0, 0.1, 100, 0), 1.0);
        assert!((linear_schedule(1.0, 0.1, 100, 50) - 0.55).abs() < 1e-12);
        assert!((linear_schedule(1.0, 0.1, 100, 1000) - 0.1).abs() < 1e-12);
        assert_eq!(linear_schedule(1.0, 0.1, 0, 0), 0.1);
    }
}
