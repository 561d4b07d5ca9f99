//! stats: figures over several training seeds as the field's best practice asks (Agarwal et al.
//! 2021, "Deep RL at the edge of the statistical precipice", the `rliable` library) — the mean,
//! the interquartile mean, the min and the max, and a 95 % percentile-bootstrap interval. Pure
//! arithmetic beside the flow, used by `aggregate` (the experiment tables) and the noise
//! experiment.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Bootstrap resamples per interval (rliable's default, 50,000; a 10-seed IQM takes ~15 ms).
pub const BOOTSTRAP_REPS: usize = 50_000;

/// The seed of the bootstrap's own stream. The resampling is part of a reported figure, so it
/// is fixed: the same runs always give the same interval.
const BOOTSTRAP_SEED: u64 = 0x5EED_B007;

/// The interquartile mean, exactly as rliable computes it (`scipy.stats.trim_mean(x, 0.25)`):
/// sort, cut ⌊n/4⌋ values from each end, average the rest. NaN for no values.
pub fn iqm(xs: &[f64]) -> f64 {
    let mut sorted = xs.to_vec();
    sorted.sort_by(f64::total_cmp);
    iqm_sorted(&sorted)
}

fn iqm_sorted(sorted: &[f64]) -> f64 {
    let cut = sorted.len() / 4;
    let middle = &sorted[cut..sorted.len() - cut];
    middle.iter().sum::<f64>() / middle.len() as f64
}

/// The arithmetic mean; NaN for no values.
pub fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// The `q`-quantile of sorted values by linear interpolation between order statistics
/// (numpy's default `percentile` method): position q·(n − 1).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, frac) = (pos.floor() as usize, pos.fract());
    match sorted.get(lo + 1) {
        Some(&hi) if frac > 0.0 => sorted[lo] + frac * (hi - sorted[lo]),
        _ => sorted[lo],
    }
}

/// A two-sided interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Interval {
    /// Lower end.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

/// The 95 % percentile-bootstrap interval of `statistic` over `xs` (rliable's method for one
/// task): `reps` resamples of n values drawn with replacement, the statistic of each, and the
/// 2.5 % and 97.5 % quantiles of those. Degenerate (both ends the statistic) for one value.
pub fn bootstrap_interval(xs: &[f64], reps: usize, statistic: fn(&[f64]) -> f64) -> Interval {
    if xs.len() < 2 {
        let s = statistic(xs);
        return Interval { low: s, high: s };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut sample = vec![0.0; xs.len()];
    let mut stats: Vec<f64> = (0..reps)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = xs[rng.random_range(0..xs.len())];
            }
            statistic(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    Interval {
        low: quantile_sorted(&stats, 0.025),
        high: quantile_sorted(&stats, 0.975),
    }
}

/// One figure over several runs: what an experiment table shows of it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Aggregate {
    /// Number of runs.
    pub n: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Interquartile mean ([`iqm`]).
    pub iqm: f64,
    /// 95 % bootstrap interval of the IQM.
    pub iqm_interval: Interval,
    /// Smallest value (the worst seed for success rates).
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Aggregate {
    /// The aggregate of `xs`, NaN values left out (a run without the figure); `None` when no
    /// value is left.
    pub fn of(xs: &[f64]) -> Option<Aggregate> {
        let xs: Vec<f64> = xs.iter().copied().filter(|x| !x.is_nan()).collect();
        if xs.is_empty() {
            return None;
        }
        let iqm_fn: fn(&[f64]) -> f64 = iqm;
        Some(Aggregate {
            n: xs.len(),
            mean: mean(&xs),
            iqm: iqm(&xs),
            iqm_interval: bootstrap_interval(&xs, BOOTSTRAP_REPS, iqm_fn),
            min: xs.iter().copied().fold(f64::INFINITY, f64::min),
            max: xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

/// A mean and its 95 % interval, as an experiment's table shows a figure: sampled (the mean
/// of values and its bootstrap interval), exact (no interval: the figure itself), or plain (one
/// value, no interval). `lo` and `hi` are NaN when there is no interval and equal to the mean
/// when `exact`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    /// The mean (or the exact figure).
    pub mean: f64,
    /// Lower end of the 95 % interval.
    pub lo: f64,
    /// Upper end of the 95 % interval.
    pub hi: f64,
    /// The figure is exact: computed, not sampled.
    pub exact: bool,
}

impl Estimate {
    /// An exact figure.
    pub fn exact(v: f64) -> Estimate {
        Estimate {
            mean: v,
            lo: v,
            hi: v,
            exact: true,
        }
    }

    /// One value, without an interval.
    pub fn plain(v: f64) -> Estimate {
        Estimate {
            mean: v,
            lo: f64::NAN,
            hi: f64::NAN,
            exact: false,
        }
    }

    /// The mean of `xs` and its 95 % percentile-bootstrap interval ([`bootstrap_interval`]
    /// of the mean, `reps` resamples with the module's fixed seed, so a table repeats
    /// exactly). One value: no interval; none: NaN.
    pub fn bootstrap(xs: &[f64], reps: usize) -> Estimate {
        if xs.len() < 2 {
            return Estimate::plain(if xs.is_empty() { f64::NAN } else { xs[0] });
        }
        let i = bootstrap_interval(xs, reps, mean);
        Estimate {
            mean: mean(xs),
            lo: i.low,
            hi: i.high,
            exact: false,
        }
    }

    /// "m [lo, hi]" with `digits` decimals, scaled by `scale`; "m (exact)", "m", or "—" when
    /// the mean is not finite.
    pub fn show(&self, scale: f64, digits: usize) -> String {
        let (m, lo, hi) = (self.mean * scale, self.lo * scale, self.hi * scale);
        if !m.is_finite() {
            "—".into()
        } else if lo.is_nan() || hi.is_nan() {
            format!("{m:.digits$}")
        } else if self.exact {
            format!("{m:.digits$} (exact)")
        } else {
            format!("{m:.digits$} [{lo:.digits$}, {hi:.digits$}]")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// By hand: one value has no interval; equal values an interval of width 0; the interval of
    /// 0, …, 9 holds the mean 4.5 and lies inside [0, 9]; the same input gives the same interval.
    #[test]
    fn an_estimate_is_a_mean_with_its_bootstrap_interval() {
        let one = Estimate::bootstrap(&[3.0], 2_000);
        assert_eq!(one.mean, 3.0);
        assert!(one.lo.is_nan());
        let same = Estimate::bootstrap(&[2.0; 5], 2_000);
        assert_eq!((same.mean, same.lo, same.hi), (2.0, 2.0, 2.0));
        let xs: Vec<f64> = (0..10).map(f64::from).collect();
        let a = Estimate::bootstrap(&xs, 2_000);
        assert_eq!(a.mean, 4.5);
        assert!(
            a.lo < 4.5 && a.hi > 4.5 && a.lo >= 0.0 && a.hi <= 9.0,
            "{a:?}"
        );
        let b = Estimate::bootstrap(&xs, 2_000);
        assert_eq!((a.lo, a.hi), (b.lo, b.hi));
    }

    #[test]
    fn estimates_are_shown_by_kind() {
        assert_eq!(Estimate::exact(0.5).show(100.0, 1), "50.0 (exact)");
        assert_eq!(Estimate::plain(1.25).show(1.0, 2), "1.25");
        let i = Estimate {
            mean: 0.5,
            lo: 0.4,
            hi: 0.6,
            exact: false,
        };
        assert_eq!(i.show(100.0, 1), "50.0 [40.0, 60.0]");
        assert_eq!(Estimate::plain(f64::NAN).show(1.0, 2), "—");
    }

    /// By hand: an interval with one end unknown (NaN) is no interval, so only the mean is
    /// shown, with either end missing.
    #[test]
    fn an_interval_missing_one_end_shows_the_mean_alone() {
        for (lo, hi) in [(f64::NAN, 0.6), (0.4, f64::NAN)] {
            let half = Estimate {
                mean: 0.5,
                lo,
                hi,
                exact: false,
            };
            assert_eq!(half.show(100.0, 1), "50.0");
        }
    }

    /// Values checked against `scipy.stats.trim_mean(x, 0.25)` by hand: for 1..=10 it cuts
    /// two from each end and averages 3..=8 (5.5); for 1..=7 it cuts one from each end,
    /// averaging 2..=6 (4); below four values it cuts nothing.
    #[test]
    fn the_iqm_is_scipys_trimmed_mean() {
        let ten: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(iqm(&ten), 5.5);
        let seven: Vec<f64> = [7.0, 1.0, 3.0, 2.0, 6.0, 5.0, 4.0].to_vec();
        assert_eq!(iqm(&seven), 4.0);
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), 4.0);
        // An outlier seed moves the mean but not the IQM.
        let mut outlier = ten.clone();
        outlier[0] = -1000.0;
        assert_eq!(iqm(&outlier), 5.5);
        assert!(iqm(&[]).is_nan());
    }

    /// numpy.percentile([1, 2, 3, 4], 25) = 1.75 and (…, 97.5) = 3.925 (position q·(n − 1)).
    #[test]
    fn quantiles_interpolate_like_numpy() {
        let xs = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&xs, 0.25), 1.75);
        assert!((quantile_sorted(&xs, 0.975) - 3.925).abs() < 1e-12);
        assert_eq!(quantile_sorted(&xs, 0.0), 1.0);
        assert_eq!(quantile_sorted(&xs, 1.0), 4.0);
    }

    /// By hand: a position on an order statistic is that value, whatever its neighbour. The
    /// median of [0, 1, ∞] sits at position 0.5 · 2 = 1, the value 1; q = 0 of [1, ∞] at 0,
    /// the value 1. Interpolating there anyway would give 1 + 0 · ∞ = NaN.
    #[test]
    fn a_quantile_on_an_order_statistic_ignores_an_infinite_neighbour() {
        assert_eq!(quantile_sorted(&[0.0, 1.0, f64::INFINITY], 0.5), 1.0);
        assert_eq!(quantile_sorted(&[1.0, f64::INFINITY], 0.0), 1.0);
    }

    #[test]
    fn the_interval_brackets_the_iqm_is_deterministic_and_collapses_on_equal_values() {
        let xs = [0.99, 0.995, 1.0, 0.998, 0.97, 1.0, 0.999, 0.993, 1.0, 0.996];
        let a = Aggregate::of(&xs).unwrap();
        assert!(
            a.iqm_interval.low <= a.iqm && a.iqm <= a.iqm_interval.high,
            "{a:?}"
        );
        assert!(a.iqm_interval.low >= a.min && a.iqm_interval.high <= a.max);
        assert!(a.iqm_interval.low < a.iqm_interval.high);
        assert_eq!(a, Aggregate::of(&xs).unwrap());
        assert_eq!((a.min, a.max, a.n), (0.97, 1.0, 10));
        let same = Aggregate::of(&[0.5; 6]).unwrap();
        assert_eq!(
            same.iqm_interval,
            Interval {
                low: 0.5,
                high: 0.5
            }
        );
        let one = Aggregate::of(&[0.25, f64::NAN]).unwrap();
        assert_eq!(
            (one.n, one.iqm_interval.low, one.iqm_interval.high),
            (1, 0.25, 0.25)
        );
        assert_eq!(Aggregate::of(&[f64::NAN]), None);
    }

    /// The bootstrap distribution of the mean of {0, 1} (n = 2) puts mass ¼, ½, ¼ on 0, ½, 1,
    /// so its 2.5 % and 97.5 % quantiles are 0 and 1.
    #[test]
    fn a_two_point_bootstrap_has_the_derived_ends() {
        let iv = bootstrap_interval(&[0.0, 1.0], 4000, mean);
        assert_eq!(
            iv,
            Interval {
                low: 0.0,
                high: 1.0
            }
        );
    }

    /// Two values are enough for an interval: the estimate of {0, 1} is their mean ½ with the
    /// two-point bootstrap's ends derived above, 0 and 1 (not the one-value estimate).
    #[test]
    fn two_values_give_an_estimate_with_an_interval() {
        assert_eq!(
            Estimate::bootstrap(&[0.0, 1.0], 4000),
            Estimate {
                mean: 0.5,
                lo: 0.0,
                hi: 1.0,
                exact: false,
            }
        );
    }
}
