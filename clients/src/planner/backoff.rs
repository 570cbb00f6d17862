//! Retry delays: exponential growth to a ceiling, spread by jitter.

use std::time::Duration;

use rand::Rng;

use super::config::RetryPolicy;

/// Delay before retry number `retry` (1 = the first retry), before jitter:
/// `min(initial · multiplier^(retry−1), max)`.
pub fn base_delay(policy: &RetryPolicy, retry: u32) -> Duration {
    let exp = policy.multiplier.powi(retry.saturating_sub(1).min(63) as i32);
    let secs = (policy.initial_backoff.as_secs_f64() * exp).min(policy.max_backoff.as_secs_f64());
    Duration::from_secs_f64(secs)
}

/// `base_delay` scaled by a uniform factor in [1 − jitter, 1 + jitter], drawn from `rng`.
pub fn delay(policy: &RetryPolicy, retry: u32, rng: &mut impl Rng) -> Duration {
    let base = base_delay(policy, retry).as_secs_f64();
    let factor = if policy.jitter > 0.0 { rng.random_range(1.0 - policy.jitter..=1.0 + policy.jitter) } else { 1.0 };
    Duration::from_secs_f64(base * factor)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn policy() -> RetryPolicy {
        RetryPolicy {
            max_attempts: 10,
            initial_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_millis(1_000),
            multiplier: 2.0,
            jitter: 0.2,
        }
    }

    #[test]
    fn grows_exponentially_to_the_ceiling() {
        let p = policy();
        let ms: Vec<u128> = (1..=7).map(|r| base_delay(&p, r).as_millis()).collect();
        // 50·2^(r−1), capped at 1000.
        assert_eq!(ms, vec![50, 100, 200, 400, 800, 1000, 1000]);
        assert_eq!(base_delay(&p, 1000), Duration::from_millis(1000), "no overflow for huge retry counts");
    }

    #[test]
    fn jitter_stays_within_its_band_and_spreads() {
        let p = policy();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let draws: Vec<f64> = (0..200).map(|_| delay(&p, 3, &mut rng).as_secs_f64() * 1e3).collect();
        assert!(draws.iter().all(|&d| (160.0 - 1e-9..=240.0 + 1e-9).contains(&d)), "200 ms ± 20 %");
        let (lo, hi) = draws.iter().fold((f64::MAX, f64::MIN), |(a, b), &d| (a.min(d), b.max(d)));
        assert!(hi - lo > 40.0, "jitter spreads the delays: {lo}..{hi}");
        let none = RetryPolicy { jitter: 0.0, ..p };
        assert_eq!(delay(&none, 2, &mut rng), Duration::from_millis(100));
    }
}
