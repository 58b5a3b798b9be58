//! The pixel mask (`[depth] mask`: true where a pixel is needed) as the stage's setup
//! carries it over the wire: alternating run lengths.

/// A mask (true: needed) as alternating run lengths, the first of needed pixels.
pub fn mask_runs(needed: &[bool]) -> Vec<u32> {
    let mut runs = Vec::new();
    let (mut want, mut len) = (true, 0u32);
    for &n in needed {
        if n == want {
            len += 1;
        } else {
            runs.push(len);
            (want, len) = (n, 1);
        }
    }
    runs.push(len);
    runs
}

/// The mask that [`mask_runs`] gave.
pub fn mask_from_runs(runs: &[u32]) -> Vec<bool> {
    let mut out = Vec::with_capacity(runs.iter().map(|&r| r as usize).sum());
    for (k, &r) in runs.iter().enumerate() {
        out.extend(std::iter::repeat_n(k % 2 == 0, r as usize));
    }
    out
}
