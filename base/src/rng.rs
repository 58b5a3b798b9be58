//! Seeded pseudo-random numbers: the simulated world, random delay sets, the tests' noise.
//!
//! The simulator must be reproducible across platforms and crate upgrades: a seed in a test
//! or a study names one exact world. So the generator is written here (xoshiro256++ seeded
//! through SplitMix64, the construction its authors recommend) rather than taken from a
//! crate whose stream may change between versions.

/// xoshiro256++ generator (Blackman & Vigna), period 2^256 - 1.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator whose whole stream is determined by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let mut next = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Rng {
            s: [next(), next(), next(), next()],
        }
    }

    /// An independent stream for sub-task `index` (a row band, a realisation).
    pub fn fork(&self, index: u64) -> Self {
        Rng::new(self.s[0] ^ index.wrapping_mul(0xD134_2543_DE82_EF95) ^ self.s[3].rotate_left(17))
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = (self.s[0].wrapping_add(self.s[3]))
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, n) for n > 0 (Lemire's multiply-shift, bias below 2^-64 n).
    pub fn below(&mut self, n: u64) -> u64 {
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }

    /// One fair bit.
    pub fn bit(&mut self) -> bool {
        self.next_u64() >> 63 == 1
    }

    /// A standard normal deviate: the ziggurat of Marsaglia & Tsang (2000) in Doornik's
    /// form (2005, "An improved ziggurat method to generate normal random samples"), whose
    /// layer and abscissa come from disjoint bits of one draw. Nearly every call costs one
    /// draw, one comparison and one multiplication (97 % of draws land inside a layer's
    /// sure part); the simulated camera draws a normal for each tap of every pixel of every
    /// frame, and Box–Muller's logarithm and sine were most of a frame's rendering time.
    pub fn normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let bits = self.next_u64();
            let i = (bits & 0x7F) as usize;
            // Uniform in [-1, 1) from the 53 high bits.
            let u = 2.0 * ((bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) - 1.0;
            if u.abs() < z.r[i] {
                return u * z.x[i];
            }
            if i == 0 {
                return self.normal_tail(u < 0.0);
            }
            // The wedge between rectangle i and the curve.
            let x = u * z.x[i];
            let f0 = (-0.5 * (z.x[i] * z.x[i] - x * x)).exp();
            let f1 = (-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x)).exp();
            if f1 + self.uniform() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// A normal deviate beyond the ziggurat's base, |x| > [`ZIG_R`] (Marsaglia's tail
    /// method), negative if asked.
    fn normal_tail(&mut self, negative: bool) -> f64 {
        loop {
            // 1 - uniform() lies in (0, 1], so the logarithms are finite.
            let x = (1.0 - self.uniform()).ln() / ZIG_R;
            let y = (1.0 - self.uniform()).ln();
            if -2.0 * y >= x * x {
                return if negative { x - ZIG_R } else { ZIG_R - x };
            }
        }
    }
}

/// Layers of the ziggurat.
const ZIG_LAYERS: usize = 128;
/// Where the base layer's tail begins, and each layer's area (Marsaglia & Tsang's values
/// for 128 layers under exp(-x^2 / 2)).
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_V: f64 = 9.912_563_035_262_17e-3;

/// The ziggurat's abscissae: `x[i]` the right edge of layer i (`x[0]` the base's
/// equivalent width V / f(R), `x[1]` = R, `x[128]` = 0), and `r[i]` = x[i + 1] / x[i], the
/// share of layer i inside the curve for sure.
struct Ziggurat {
    x: [f64; ZIG_LAYERS + 1],
    r: [f64; ZIG_LAYERS],
}

fn ziggurat() -> &'static Ziggurat {
    static Z: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    Z.get_or_init(|| {
        let mut x = [0.0; ZIG_LAYERS + 1];
        let mut f = (-0.5 * ZIG_R * ZIG_R).exp();
        x[0] = ZIG_V / f;
        x[1] = ZIG_R;
        for i in 2..ZIG_LAYERS {
            x[i] = (-2.0 * (ZIG_V / x[i - 1] + f).ln()).sqrt();
            f = (-0.5 * x[i] * x[i]).exp();
        }
        let r = std::array::from_fn(|i| x[i + 1] / x[i]);
        Ziggurat { x, r }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_different_seed_differs() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let mut c = Rng::new(8);
        let xa: Vec<u64> = (0..16).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..16).map(|_| b.next_u64()).collect();
        let xc: Vec<u64> = (0..16).map(|_| c.next_u64()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
    }

    #[test]
    fn normal_has_unit_variance_and_zero_mean() {
        let mut r = Rng::new(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let kurt = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64 / var.powi(2);
        // Standard errors: 1/sqrt(n) = 0.0022 for the mean, sqrt(2/n) = 0.0032 for the
        // variance, sqrt(24/n) = 0.011 for the kurtosis (3 for a normal).
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        assert!((kurt - 3.0).abs() < 0.06, "kurtosis {kurt}");
    }

    /// P(a < Z < b) for a standard normal, by Simpson's rule on the density (no erf in std).
    fn normal_mass(a: f64, b: f64) -> f64 {
        let k = 200;
        let h = (b - a) / k as f64;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let inner: f64 = (1..k)
            .map(|j| pdf(a + j as f64 * h) * if j % 2 == 1 { 4.0 } else { 2.0 })
            .sum();
        (pdf(a) + inner + pdf(b)) * h / 3.0
    }

    #[test]
    fn normal_matches_the_density_in_every_bin_and_in_the_tails() {
        // 48 bins of 0.25 over [-6, 6] plus the two tails beyond, against the exact mass:
        // a chi-square test (49 degrees of freedom: p = 1e-6 at 100), and separately the
        // tails past the ziggurat's base (|z| > 3.44, mass 5.8e-4), where a wrong tail
        // sampler would show.
        let mut r = Rng::new(11);
        let n = 4_000_000usize;
        let (lo, w, bins) = (-6.0, 0.25, 48);
        let mut counts = vec![0usize; bins + 2];
        let mut beyond_r = 0usize;
        for _ in 0..n {
            let z = r.normal();
            assert!(z.is_finite());
            if z.abs() > ZIG_R {
                beyond_r += 1;
            }
            let b = ((z - lo) / w).floor();
            let k = if b < 0.0 {
                0
            } else if b >= bins as f64 {
                bins + 1
            } else {
                b as usize + 1
            };
            counts[k] += 1;
        }
        let mut chi2 = 0.0;
        for (k, &c) in counts.iter().enumerate() {
            let p = match k {
                0 => normal_mass(-40.0, lo),
                k if k == bins + 1 => normal_mass(-lo, 40.0),
                k => {
                    let a = lo + (k - 1) as f64 * w;
                    normal_mass(a, a + w)
                }
            };
            let e = p * n as f64;
            if e > 5.0 {
                chi2 += (c as f64 - e).powi(2) / e;
            }
        }
        assert!(chi2 < 100.0, "chi-square {chi2:.1} over {} bins", bins + 2);
        let p_tail = 2.0 * normal_mass(ZIG_R, 40.0);
        let e = p_tail * n as f64;
        // Poisson spread sqrt(e) = 48: five of them.
        assert!(
            (beyond_r as f64 - e).abs() < 5.0 * e.sqrt(),
            "{beyond_r} beyond {ZIG_R}, expected {e:.0}"
        );
    }

    #[test]
    fn the_ziggurat_layers_have_equal_areas_and_close_at_zero() {
        // Each layer i >= 1 is x[i] wide and f(x[i+1]) - f(x[i]) tall: area V; and the
        // recursion must land near 0 at the top (x[127] small, f(x[127]) + V / x[127] = 1).
        let z = ziggurat();
        let f = |x: f64| (-0.5 * x * x).exp();
        for i in 1..ZIG_LAYERS - 1 {
            let area = z.x[i] * (f(z.x[i + 1]) - f(z.x[i]));
            assert!((area - ZIG_V).abs() < 1e-12, "layer {i}: {area}");
        }
        let top = ZIG_LAYERS - 1;
        assert!((f(z.x[top]) + ZIG_V / z.x[top] - 1.0).abs() < 1e-9);
        assert_eq!(z.x[ZIG_LAYERS], 0.0);
    }

    #[test]
    fn uniform_stays_in_range_and_below_is_fair() {
        let mut r = Rng::new(3);
        let mut counts = [0usize; 4];
        for _ in 0..40_000 {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            counts[r.below(4) as usize] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
    }
}
