//! Reward shaping tolerances, as the DeepMind Control Suite defines them: 1 inside the bounds,
//! falling off outside them with a sigmoid shape that equals `value_at_margin` at `margin`.

/// The shape of the fall-off outside the bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sigmoid {
    /// exp(-0.5 (x s)^2) with s = sqrt(-2 ln v): v at distance 1.
    Gaussian,
    /// 1 - (x s)^2 with s = sqrt(1 - v) while |x s| < 1, else 0.
    Quadratic,
}

/// Tolerance of `x` to `[lower, upper]`: 1 inside; outside, `sigmoid(d / margin)` where `d` is
/// the distance to the nearest bound. With `margin == 0` it is an indicator of the bounds.
pub fn tolerance(
    x: f64,
    lower: f64,
    upper: f64,
    margin: f64,
    sigmoid: Sigmoid,
    value_at_margin: f64,
) -> f64 {
    debug_assert!(lower <= upper && margin >= 0.0);
    let inside = (lower..=upper).contains(&x);
    if margin == 0.0 {
        return if inside { 1.0 } else { 0.0 };
    }
    if inside {
        return 1.0;
    }
    let d = if x < lower { lower - x } else { x - upper } / margin;
    match sigmoid {
        Sigmoid::Gaussian => {
            let s = (-2.0 * value_at_margin.ln()).sqrt();
            (-0.5 * (d * s).powi(2)).exp()
        }
        Sigmoid::Quadratic => {
            let s = (1.0 - value_at_margin).sqrt();
            let sx = d * s;
            if sx.abs() < 1.0 { 1.0 - sx * sx } else { 0.0 }
        }
    }
}

/// Gaussian tolerance with bounds (0, 0) and value 0.1 at the margin (DMC's default).
pub fn gaussian(x: f64, margin: f64) -> f64 {
    tolerance(x, 0.0, 0.0, margin, Sigmoid::Gaussian, 0.1)
}

/// dm_control's `rewards.tolerance` with the `linear` sigmoid (the sigmoids of [`tolerance`] are
/// smooth): 1 inside `[lower, upper]`; outside, with `d` the distance to the nearer bound
/// over `margin`, `1 - d (1 - value_at_margin)` while that is positive, else 0. With
/// `margin == 0` it is an indicator of the bounds.
pub fn linear_tolerance(x: f64, lower: f64, upper: f64, margin: f64, value_at_margin: f64) -> f64 {
    debug_assert!(lower <= upper && margin >= 0.0);
    debug_assert!((0.0..1.0).contains(&value_at_margin));
    if (lower..=upper).contains(&x) {
        return 1.0;
    }
    if margin == 0.0 {
        return 0.0;
    }
    let d = (if x < lower { lower - x } else { x - upper }) / margin;
    let scaled = d * (1.0 - value_at_margin);
    if scaled.abs() < 1.0 {
        1.0 - scaled
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_is_one_at_zero_and_tenth_at_margin() {
        assert_eq!(gaussian(0.0, 2.0), 1.0);
        assert!((gaussian(2.0, 2.0) - 0.1).abs() < 1e-12);
        assert!((gaussian(-5.0, 5.0) - 0.1).abs() < 1e-12);
        // s = sqrt(-2 ln 0.1) = 2.1460; at x = 1, margin 2: exp(-0.5 (0.5 s)^2) = 0.5623
        assert!((gaussian(1.0, 2.0) - 0.562_341_325).abs() < 1e-8);
    }

    #[test]
    fn quadratic_zero_at_margin_and_beyond() {
        let q = |u: f64| tolerance(u, 0.0, 0.0, 1.0, Sigmoid::Quadratic, 0.0);
        assert_eq!(q(0.0), 1.0);
        assert!((q(0.5) - 0.75).abs() < 1e-12);
        assert_eq!(q(1.0), 0.0);
        assert_eq!(q(-1.5), 0.0);
    }

    #[test]
    fn bounds_indicator() {
        assert_eq!(
            tolerance(0.2, -0.25, 0.25, 0.0, Sigmoid::Gaussian, 0.1),
            1.0
        );
        assert_eq!(
            tolerance(0.3, -0.25, 0.25, 0.0, Sigmoid::Gaussian, 0.1),
            0.0
        );
    }
}
