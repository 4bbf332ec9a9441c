//! `--vary KEY=DIST`: Monte Carlo perturbations of scenario keys in a campaign.
//!
//! `uniform(a,b)` and `normal(mean,std)` (rand_distr). Each run's draws come from a
//! Xoshiro256++ generator seeded by the run's seed and the variation's index, so a campaign
//! is reproducible and adding a variation does not change the others' draws.

use lasso_core::scenario::{Scenario, ScenarioError};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand_distr::{Distribution, Normal, Uniform};

/// A distribution of one key.
#[derive(Debug, Clone, PartialEq)]
pub enum Dist {
    /// Uniform on [lo, hi).
    Uniform(f64, f64),
    /// Normal(mean, std).
    Normal(f64, f64),
}

/// One `--vary` argument.
#[derive(Debug, Clone, PartialEq)]
pub struct Variation {
    /// The scenario key, as for `--set`.
    pub key: String,
    /// Its distribution.
    pub dist: Dist,
}

fn bad(arg: &str, reason: &str) -> ScenarioError {
    ScenarioError::Override { key: arg.to_string(), reason: format!("--vary: {reason}") }
}

impl Variation {
    /// Parses `key=uniform(a,b)` or `key=normal(mean,std)`.
    pub fn parse(arg: &str) -> Result<Variation, ScenarioError> {
        let (key, dist) =
            arg.split_once('=').ok_or_else(|| bad(arg, "expected KEY=uniform(a,b) or KEY=normal(m,s)"))?;
        let dist = dist.trim();
        let (name, rest) =
            dist.split_once('(').ok_or_else(|| bad(arg, "expected a distribution like uniform(-1,1)"))?;
        let inner = rest.strip_suffix(')').ok_or_else(|| bad(arg, "missing ')'"))?;
        let nums: Vec<f64> = inner
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad(arg, "parameters must be numbers"))?;
        if nums.len() != 2 || nums.iter().any(|x| !x.is_finite()) {
            return Err(bad(arg, "a distribution takes two finite numbers"));
        }
        let dist = match name.trim() {
            "uniform" if nums[0] < nums[1] => Dist::Uniform(nums[0], nums[1]),
            "uniform" => return Err(bad(arg, "uniform(a,b) needs a < b")),
            "normal" if nums[1] > 0.0 => Dist::Normal(nums[0], nums[1]),
            "normal" => return Err(bad(arg, "normal(mean,std) needs std > 0")),
            other => return Err(bad(arg, &format!("unknown distribution `{other}` (uniform, normal)"))),
        };
        Ok(Variation { key: key.trim().to_string(), dist })
    }

    /// The value for a run seeded `seed`, as variation number `index`.
    pub fn draw(&self, seed: u64, index: usize) -> f64 {
        let mut rng =
            Xoshiro256PlusPlus::seed_from_u64(seed ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        match self.dist {
            Dist::Uniform(a, b) => Uniform::new(a, b).map_or(a, |u| u.sample(&mut rng)),
            Dist::Normal(m, s) => Normal::new(m, s).map_or(m, |d| d.sample(&mut rng)),
        }
    }
}

/// `base` with every variation drawn for a run seeded `seed`, validated.
pub fn apply(base: &Scenario, vars: &[Variation], seed: u64) -> Result<Scenario, ScenarioError> {
    let mut s = base.clone();
    let sets: Vec<String> =
        vars.iter().enumerate().map(|(i, v)| format!("{}={}", v.key, v.draw(seed, i))).collect();
    s.apply_overrides(&sets)?;
    s.validate()?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variations_parse_and_reject_what_they_should() {
        let v = Variation::parse("target.lateral_accel_mps2=uniform(-1,1)").unwrap();
        assert_eq!(v.dist, Dist::Uniform(-1.0, 1.0));
        assert_eq!(
            Variation::parse("target.heading_deg=normal(180, 20)").unwrap().dist,
            Dist::Normal(180.0, 20.0)
        );
        for bad in
            ["x", "k=uniform(1,1)", "k=normal(0,-1)", "k=cauchy(0,1)", "k=uniform(a,b)", "k=uniform(1,2"]
        {
            assert!(Variation::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn draws_are_reproducible_within_bounds_and_differ_between_runs() {
        let v = Variation::parse("k=uniform(-1,1)").unwrap();
        let draws: Vec<f64> = (0..1000).map(|s| v.draw(s, 0)).collect();
        assert!(draws.iter().all(|x| (-1.0..1.0).contains(x)));
        assert_eq!(v.draw(7, 0), v.draw(7, 0));
        assert_ne!(v.draw(7, 0), v.draw(8, 0));
        let mean = draws.iter().sum::<f64>() / 1000.0;
        assert!(mean.abs() < 0.1, "mean {mean}");
    }

    #[test]
    fn applying_a_variation_changes_the_key_and_validates() {
        let base = Scenario::default();
        let v = vec![Variation::parse("target.lateral_accel_mps2=uniform(-1,1)").unwrap()];
        let s = apply(&base, &v, 3).unwrap();
        assert_ne!(s.target.lateral_accel_mps2, base.target.lateral_accel_mps2);
        let bad = vec![Variation::parse("target.radius_m=uniform(-3,-2)").unwrap()];
        assert!(apply(&base, &bad, 3).is_err());
    }
}
