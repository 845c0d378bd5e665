//! Seeded Gaussian noise for sensors and radar (xoshiro256** + Box-Muller, stable across versions).

use super::rng::SplitMix64;

/// Deterministic Gaussian source; the same seed gives the same draws on every platform.
#[derive(Debug, Clone)]
pub struct GaussianNoise {
    s: [u64; 4],
    spare: Option<f64>,
}

impl GaussianNoise {
    /// Seeds the generator through SplitMix64, as xoshiro's authors recommend.
    pub fn new(seed: u64) -> Self {
        let mut seeder = SplitMix64::new(seed);
        Self {
            s: [
                seeder.next_u64(),
                seeder.next_u64(),
                seeder.next_u64(),
                seeder.next_u64(),
            ],
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in (0, 1], never 0 so that the logarithm below is finite.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal draw.
    pub fn standard_normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let r = (-2.0 * self.uniform().ln()).sqrt();
        let th = 2.0 * std::f64::consts::PI * self.uniform();
        self.spare = Some(r * th.sin());
        r * th.cos()
    }

    /// Normal draw with standard deviation `std`; no draw is consumed when `std == 0`.
    pub fn normal(&mut self, std: f64) -> f64 {
        if std == 0.0 {
            0.0
        } else {
            std * self.standard_normal()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_and_standard() {
        let mut a = GaussianNoise::new(7);
        let mut b = GaussianNoise::new(7);
        let n = 200_000;
        let mut sum = 0.0;
        let mut sq = 0.0;
        for _ in 0..n {
            let x = a.standard_normal();
            assert_eq!(x, b.standard_normal());
            sum += x;
            sq += x * x;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert_ne!(
            GaussianNoise::new(8).standard_normal(),
            GaussianNoise::new(7).standard_normal()
        );
    }

    /// First draws computed with the code before the SplitMix64 seeding moved to `rng`.
    #[test]
    fn draws_are_pinned() {
        let bits = |seed| {
            let mut g = GaussianNoise::new(seed);
            [(); 4].map(|()| g.standard_normal().to_bits())
        };
        assert_eq!(
            bits(0),
            [
                0xbf8c_e406_4b3a_e66e,
                0xbff0_232b_91aa_a7a5,
                0xbffd_88c9_4998_0296,
                0x3ff1_1223_5001_150c
            ]
        );
        assert_eq!(
            bits(0x5eed),
            [
                0x3fd1_746c_1ee1_6d5c,
                0xbfcf_b42e_7212_edd8,
                0x3fe2_4009_b619_b359,
                0xbfb7_6846_49f5_07bb
            ]
        );
        let mut g = GaussianNoise::new(7);
        assert_eq!(g.uniform().to_bits(), 0x3fe6_6b1f_5ee9_df2f);
    }
}
