//! Progress bars of the long work: the studies and the offline commands.

/// A progress bar on stderr (indicatif) when it is a terminal, nothing otherwise: the
/// studies and the offline commands (`simulate`, `depth`, `record`, `replay`) show one.
pub struct Progress {
    bar: indicatif::ProgressBar,
}

impl Progress {
    /// A bar of `total` steps labelled `label`.
    pub fn new(label: &str, total: usize) -> Progress {
        let bar = indicatif::ProgressBar::with_draw_target(
            Some(total.max(1) as u64),
            indicatif::ProgressDrawTarget::stderr(),
        );
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {elapsed}, eta {eta}",
            )
            .expect("a valid template")
            .progress_chars("#> "),
        );
        bar.set_prefix(label.to_string());
        Progress { bar }
    }

    /// A counter without a known end (a recording's sweeps).
    pub fn counter(label: &str) -> Progress {
        let bar =
            indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stderr());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} {spinner} {pos} {elapsed}")
                .expect("a valid template"),
        );
        bar.set_prefix(label.to_string());
        Progress { bar }
    }

    /// One step done.
    pub fn tick(&mut self) {
        self.bar.inc(1);
        if self.bar.length().is_some_and(|n| self.bar.position() >= n) {
            self.bar.finish();
        }
    }

    /// Whether the bar is drawn (stderr is a terminal): where it is not, commands print
    /// their one line per step as before.
    pub fn drawn(&self) -> bool {
        !self.bar.is_hidden()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.abandon();
    }
}
