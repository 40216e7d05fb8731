//! Random-shift augmentation (DrQ): each image replicate-padded by `pad` pixels and cropped back
//! at a random offset, on the host before the batch is uploaded.

use tch::{Device, Tensor};

use super::noise::AgentRng;

/// `n` random crop offsets `(sy, sx)`, each in [0, 2 pad], drawn from `rng` in order (the row
/// offset of a pair before its column offset).
pub(super) fn draw_shifts(rng: &mut AgentRng, n: usize, pad: usize) -> Vec<(usize, usize)> {
    let hi = 2 * pad as u64 + 1;
    (0..n)
        .map(|_| (rng.below(hi) as usize, rng.below(hi) as usize))
        .collect()
}

/// Random shift (DrQ) on the host: replicate-pad each image of `src` (n, c, h, w) by `pad`
/// and crop back at offsets `shifts[i] = (sy, sx)` in [0, 2 pad]. Replicate padding is index
/// clamping, so this is one pass of row copies, no padded intermediate. (A device-side
/// `index` gather measured 16 ms at batch 64 on one thread; this takes about 1 ms.)
pub fn random_shift_host(
    src: &[u8],
    dims: [usize; 4],
    shifts: &[(usize, usize)],
    pad: usize,
) -> Vec<u8> {
    let [n, c, h, w] = dims;
    let mut dst = vec![0u8; src.len()];
    let clamp = |v: isize, hi: usize| v.clamp(0, hi as isize - 1) as usize;
    for (i, &(sy, sx)) in shifts.iter().enumerate().take(n) {
        let (dy, dx) = (sy as isize - pad as isize, sx as isize - pad as isize);
        for ch in 0..c {
            let img = (i * c + ch) * h * w;
            for y in 0..h {
                let sr = &src[img + clamp(y as isize + dy, h) * w..][..w];
                let dr = &mut dst[img + y * w..][..w];
                if dx.unsigned_abs() >= w {
                    let v = if dx < 0 { sr[0] } else { sr[w - 1] };
                    dr.fill(v);
                } else if dx >= 0 {
                    let d = dx as usize;
                    dr[..w - d].copy_from_slice(&sr[d..]);
                    dr[w - d..].fill(sr[w - 1]);
                } else {
                    let d = (-dx) as usize;
                    dr[..d].fill(sr[0]);
                    dr[d..].copy_from_slice(&sr[..w - d]);
                }
            }
        }
    }
    dst
}

/// [`random_shift_host`] of `src` (n, c, h, w), as a u8 tensor of that shape on `device`.
pub(super) fn random_shift_tensor(
    src: &[u8],
    dims: [usize; 4],
    shifts: &[(usize, usize)],
    pad: usize,
    device: Device,
) -> Tensor {
    let shape = dims.map(|d| d as i64);
    let v = random_shift_host(src, dims, shifts, pad);
    Tensor::from_slice(&v).view(shape).to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn random_shift_is_replicate_pad_then_crop() {
        tch::set_num_threads(1);
        let (b, c, h, w, pad) = (4usize, 2usize, 6usize, 5usize, 2usize);
        let src: Vec<u8> = (0..b * c * h * w).map(|i| (i * 7 % 251) as u8).collect();
        let shifts = [(0usize, 4usize), (2, 2), (3, 1), (4, 0)];
        let got = random_shift_host(&src, [b, c, h, w], &shifts, pad);
        let x = Tensor::from_slice(&src).view([b as i64, c as i64, h as i64, w as i64]);
        let padded = x.to_kind(Kind::Float).replication_pad2d([pad as i64; 4]);
        let got = Tensor::from_slice(&got).view([b as i64, c as i64, h as i64, w as i64]);
        for (i, &(dy, dx)) in shifts.iter().enumerate() {
            let want = padded
                .get(i as i64)
                .narrow(1, dy as i64, h as i64)
                .narrow(2, dx as i64, w as i64);
            assert!(
                got.get(i as i64).to_kind(Kind::Float).equal(&want),
                "sample {i}"
            );
        }
        // The centre shift is the identity.
        assert!(got.get(1).equal(&x.get(1)));
        // Shifts larger than the image replicate the edge.
        let big = random_shift_host(&src, [b, c, h, w], &[(0, 0); 4], 9);
        assert!(big.iter().take(h * w).all(|&v| v == src[0]));
    }
}
