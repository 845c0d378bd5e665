//! SplitMix64, the one hash and counter generator behind every seeded draw: the noise's seeding,
//! the random DoS schedules, the Bernoulli packet loss and the campaign's sampling.

/// SplitMix64's increment (the odd integer nearest 2^64 / golden ratio).
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output for state `z`: `z + gamma` through its finaliser, a bijective 64-bit
/// mix with good avalanche (also used as a hash of a few integers).
pub fn mix(z: u64) -> u64 {
    let mut x = z.wrapping_add(GAMMA);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Top 53 bits of `h` as a number in [0, 1).
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The SplitMix64 generator: a counter stepped by gamma, each state output through [`mix`].
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// Generator seeded with `seed` (its first output is `mix(seed)`).
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let out = mix(self.state);
        self.state = self.state.wrapping_add(GAMMA);
        out
    }

    /// Uniform in [0, 1).
    pub fn next_unit(&mut self) -> f64 {
        unit(self.next_u64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Outputs of the three copies this module replaced, computed with the old code: seeded
    /// runs, random schedules, packet loss and campaign draws must never change.
    #[test]
    fn outputs_are_pinned() {
        assert_eq!(mix(0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(mix(1), 0x910a_2dec_8902_5cc1);
        assert_eq!(mix(0xDEAD_BEEF), 0x4adf_b90f_68c9_eb9b);
        assert_eq!(mix(u64::MAX), 0xe4d9_7177_1b65_2c20);
        let mut g = SplitMix64::new(0x5eed);
        let first: Vec<u64> = (0..3).map(|_| g.next_u64()).collect();
        assert_eq!(
            first,
            [
                0x09f1_fd9d_03f0_a9b4,
                0x5532_7416_1bbf_8475,
                0x5d5b_ca46_96b3_43b3
            ]
        );
        // The campaign's random-sampling draw for seed 1, point 3, axis 2.
        let h = mix(mix(1 ^ 0xA5A5_5A5A_0F0F_F0F0) ^ 3u64.wrapping_mul(0x100_0000_01B3) ^ 2 << 48);
        assert_eq!(h, 0xc778_77b4_5db3_7975);
        assert_eq!(unit(u64::MAX), 1.0 - f64::EPSILON / 2.0);
    }
}
