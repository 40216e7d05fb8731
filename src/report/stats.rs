//! Statistics over seeds, the way RL results over few runs are reported (Agarwal et al. 2021,
//! "Deep RL at the edge of the statistical precipice", as rliable computes them): the mean with
//! the sample standard deviation, the interquartile mean (IQM), and a 95% confidence interval
//! of the IQM from a stratified bootstrap.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Mean of `xs`; NaN when empty.
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Sample standard deviation (divides by n - 1); 0 for a single value, NaN when empty.
pub fn sample_std(xs: &[f64]) -> f64 {
    match xs.len() {
        0 => f64::NAN,
        1 => 0.0,
        n => {
            let m = mean(xs);
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        }
    }
}

/// Population standard deviation (divides by n); NaN when empty.
pub fn population_std(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let m = mean(xs);
    (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
}

/// Mean and sample standard deviation of `xs` (see [`mean`] and [`sample_std`]), as every
/// mean ± std over seeds reports it.
pub fn mean_sample_std(xs: &[f64]) -> (f64, f64) {
    (mean(xs), sample_std(xs))
}

/// Interquartile mean: the mean of the values left after cutting `floor(n / 4)` of the
/// lowest and as many of the highest (scipy's `trim_mean(x, 0.25)`, which rliable uses). With
/// fewer than 4 values nothing is cut and it is the mean. NaN when empty.
pub fn iqm(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// The IQM of every stratified bootstrap resample of `strata` (one stratum per task, each the
/// per-seed scores): each resample draws, within every stratum, as many scores as it holds,
/// with replacement, and takes the IQM over all of them. Seeded, so the same call gives the
/// same resamples.
pub fn bootstrap_iqms(strata: &[Vec<f64>], reps: usize, seed: u64) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    let total: usize = strata.iter().map(Vec::len).sum();
    let mut sample = Vec::with_capacity(total);
    (0..reps)
        .map(|_| {
            sample.clear();
            for s in strata.iter().filter(|s| !s.is_empty()) {
                for _ in 0..s.len() {
                    sample.push(s[rng.random_range(0..s.len())]);
                }
            }
            iqm(&sample)
        })
        .collect()
}

/// Number of bootstrap resamples behind [`iqm_ci95`].
pub const BOOTSTRAP_REPS: usize = 10_000;

/// The 95% percentile interval of the IQM over [`BOOTSTRAP_REPS`] stratified bootstrap
/// resamples (the 2.5th and 97.5th percentiles, linearly interpolated). `None` without scores.
pub fn iqm_ci95(strata: &[Vec<f64>]) -> Option<(f64, f64)> {
    if strata.iter().all(Vec::is_empty) {
        return None;
    }
    let mut b = bootstrap_iqms(strata, BOOTSTRAP_REPS, 0);
    b.sort_by(f64::total_cmp);
    Some((percentile(&b, 2.5), percentile(&b, 97.5)))
}

/// The `p`-th percentile (0-100) of sorted `v`, linear between the closest ranks (numpy's
/// default).
pub fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let r = p / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (r.floor() as usize, r.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (r - lo as f64)
}

/// One group's scores at one step, summarised.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedScores {
    /// The per-seed scores, in the order given.
    pub values: Vec<f64>,
    /// Their mean.
    pub mean: f64,
    /// Their sample standard deviation (n - 1).
    pub std: f64,
    /// Their interquartile mean.
    pub iqm: f64,
    /// The 95% stratified-bootstrap interval of the IQM.
    pub iqm_ci: (f64, f64),
}

impl SeedScores {
    /// Summarises one task's per-seed scores; `None` when there are none.
    pub fn of(values: Vec<f64>) -> Option<SeedScores> {
        let ci = iqm_ci95(std::slice::from_ref(&values))?;
        Some(SeedScores {
            mean: mean(&values),
            std: sample_std(&values),
            iqm: iqm(&values),
            iqm_ci: ci,
            values,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std_by_hand() {
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
        // deviations -2, -1, 3: squares 14, over n - 1 = 2: 7
        assert!((sample_std(&[1.0, 2.0, 6.0]) - 7f64.sqrt()).abs() < 1e-12);
        assert_eq!(sample_std(&[4.0]), 0.0);
        assert!(mean(&[]).is_nan() && sample_std(&[]).is_nan());
        // 544, 463, 546: the population std is 38.7, the sample std 47.4
        assert!((sample_std(&[544.0, 463.0, 546.0]) - 47.4).abs() < 0.05);
    }

    #[test]
    fn iqm_by_hand() {
        // fewer than 4: the mean
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), 4.0);
        // 4 values: cut one each side -> mean(3, 5)
        assert_eq!(iqm(&[5.0, 1.0, 9.0, 3.0]), 4.0);
        // 5 values: cut one each side, an outlier does not move it
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0, 100.0]), 3.0);
        assert_eq!(iqm(&[-50.0, 2.0, 3.0, 4.0, 5.0]), 3.0);
        // 8 values: cut two each side -> mean(3, 4, 5, 6)
        assert_eq!(iqm(&[8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0]), 4.5);
        assert!(iqm(&[]).is_nan());
    }

    #[test]
    fn percentile_interpolates_like_numpy() {
        let v = [0.0, 10.0, 20.0, 30.0, 40.0];
        assert_eq!(percentile(&v, 0.0), 0.0);
        assert_eq!(percentile(&v, 50.0), 20.0);
        assert_eq!(percentile(&v, 100.0), 40.0);
        // rank 0.1 * 4 = 0.4 -> 4
        assert!((percentile(&v, 10.0) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn bootstrap_of_two_scores_has_the_exact_distribution() {
        // Resamples of {0, 10}: (0,0) -> 0, (0,10) or (10,0) -> 5, (10,10) -> 10, with
        // probabilities 1/4, 1/2, 1/4.
        let b = bootstrap_iqms(&[vec![0.0, 10.0]], 20_000, 3);
        let frac = |v: f64| b.iter().filter(|&&x| x == v).count() as f64 / b.len() as f64;
        assert!((frac(0.0) - 0.25).abs() < 0.015, "{}", frac(0.0));
        assert!((frac(5.0) - 0.5).abs() < 0.015, "{}", frac(5.0));
        assert!((frac(10.0) - 0.25).abs() < 0.015, "{}", frac(10.0));
        assert_eq!(iqm_ci95(&[vec![0.0, 10.0]]), Some((0.0, 10.0)));
        // a single score, or equal scores: the interval is the point
        assert_eq!(iqm_ci95(&[vec![7.0]]), Some((7.0, 7.0)));
        assert_eq!(iqm_ci95(&[vec![3.0, 3.0, 3.0]]), Some((3.0, 3.0)));
        assert_eq!(iqm_ci95(&[vec![]]), None);
    }

    #[test]
    fn bootstrap_is_stratified_and_seeded() {
        // Two strata: every resample keeps two scores from each, so with strata {0, 0} and
        // {10, 10} every resample is {0, 0, 10, 10}, whose IQM (cut 1 each side) is 5.
        let b = bootstrap_iqms(&[vec![0.0, 0.0], vec![10.0, 10.0]], 500, 1);
        assert!(b.iter().all(|&x| x == 5.0));
        // The same seed, the same resamples; the interval lies around the IQM.
        let s = vec![249.0, 632.0, 431.0, 700.0, 520.0];
        assert_eq!(
            bootstrap_iqms(std::slice::from_ref(&s), 100, 9),
            bootstrap_iqms(std::slice::from_ref(&s), 100, 9)
        );
        let sum = SeedScores::of(s).unwrap();
        // sorted 249, 431, 520, 632, 700: IQM = mean(431, 520, 632)
        assert!((sum.iqm - 527.666_666_666_666_7).abs() < 1e-9);
        assert!(sum.iqm_ci.0 < sum.iqm && sum.iqm < sum.iqm_ci.1);
        assert!(sum.iqm_ci.0 >= 249.0 && sum.iqm_ci.1 <= 700.0);
    }
}
