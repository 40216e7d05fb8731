//! A small, serialisable PCG random number generator for replay sampling.
//!
//! `rand::rngs::StdRng` cannot be written to disk, so a resumed run could not continue the
//! same sample sequence. [`ReplayRng`] is PCG-XSL-RR 128/64 (O'Neill's `pcg64`): 32 bytes
//! of state, statistically strong enough for uniform index draws, and its state can be saved
//! with [`ReplayRng::to_bytes`] or embedded in a replay file by
//! [`ReplayBuffer::save_with_rng`](super::ReplayBuffer::save_with_rng).

use rand::{RngCore, SeedableRng};

/// The 128-bit LCG multiplier of PCG64.
const MUL: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;
/// Default stream (increment) for [`ReplayRng::new`].
const DEFAULT_STREAM: u128 = 0x5851_F42D_4C95_7F2D_1405_7B7E_F767_814F;

/// PCG-XSL-RR 128/64 generator, implementing [`rand::RngCore`] and [`rand::SeedableRng`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplayRng {
    state: u128,
    inc: u128,
}

impl ReplayRng {
    /// A generator seeded from a `u64` on the default stream.
    pub fn new(seed: u64) -> Self {
        Self::with_stream(seed as u128, DEFAULT_STREAM)
    }

    /// A generator from a 128-bit seed and a stream selector (distinct streams are
    /// independent sequences).
    pub fn with_stream(seed: u128, stream: u128) -> Self {
        let mut rng = ReplayRng {
            state: 0,
            inc: (stream << 1) | 1,
        };
        rng.step();
        rng.state = rng.state.wrapping_add(seed);
        rng.step();
        rng
    }

    fn step(&mut self) {
        self.state = self.state.wrapping_mul(MUL).wrapping_add(self.inc);
    }

    /// The complete state (32 bytes, little-endian state then increment).
    pub fn to_bytes(&self) -> [u8; 32] {
        let mut out = [0u8; 32];
        out[..16].copy_from_slice(&self.state.to_le_bytes());
        out[16..].copy_from_slice(&self.inc.to_le_bytes());
        out
    }

    /// Rebuilds a generator from [`to_bytes`](Self::to_bytes); `None` if the bytes cannot be
    /// a PCG state (the increment must be odd).
    pub fn from_bytes(bytes: &[u8; 32]) -> Option<Self> {
        let state = u128::from_le_bytes(bytes[..16].try_into().ok()?);
        let inc = u128::from_le_bytes(bytes[16..].try_into().ok()?);
        (inc & 1 == 1).then_some(ReplayRng { state, inc })
    }
}

impl RngCore for ReplayRng {
    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    fn next_u64(&mut self) -> u64 {
        let old = self.state;
        self.step();
        let rot = (old >> 122) as u32;
        let xored = ((old >> 64) as u64) ^ (old as u64);
        xored.rotate_right(rot)
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        rand::rand_core::impls::fill_bytes_via_next(self, dst)
    }
}

impl SeedableRng for ReplayRng {
    type Seed = [u8; 16];

    fn from_seed(seed: Self::Seed) -> Self {
        Self::with_stream(u128::from_le_bytes(seed), DEFAULT_STREAM)
    }

    fn seed_from_u64(state: u64) -> Self {
        Self::new(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn deterministic_and_roundtrips_through_bytes() {
        let mut a = ReplayRng::new(7);
        let mut b = ReplayRng::new(7);
        let xs: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(ReplayRng::new(8).next_u64(), ReplayRng::new(7).next_u64());
        let mut c = ReplayRng::from_bytes(&a.to_bytes()).unwrap();
        assert_eq!(c.next_u64(), a.next_u64());
        assert!(ReplayRng::from_bytes(&[0u8; 32]).is_none());
    }

    #[test]
    fn uniform_enough() {
        let mut rng = ReplayRng::new(1);
        let mut counts = [0u32; 10];
        for _ in 0..100_000 {
            counts[rng.random_range(0..10usize)] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
    }
}
