//! Progress bars of long syntheses (the reproduction's), drawn on stderr when it is a
//! terminal; the libraries report progress through [`synth::Observer`] only.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use scenarios::reproduce::Progress;

/// Progress bars, hidden with `quiet` or when stderr is not a terminal.
#[derive(Clone, Copy, Debug)]
pub struct Bars {
    /// No bars.
    pub quiet: bool,
}

impl Bars {
    fn bar(&self, len: u64, msg: &str) -> ProgressBar {
        let pb = ProgressBar::new(len);
        if self.quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            pb.set_draw_target(ProgressDrawTarget::hidden());
        }
        pb.set_style(
            ProgressStyle::with_template("{spinner} {msg:40} [{bar:30}] {pos}/{len} {elapsed}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb.set_message(msg.to_string());
        pb
    }
}

/// A bar that follows the sweeps of one synthesis and clears itself when dropped.
struct SweepBar(ProgressBar);

impl synth::Observer for SweepBar {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.0.set_position(event.sweep as u64);
        self.0.set_message(format!("synthesis: residual {:.2e}", event.residual));
    }
}

impl Drop for SweepBar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

impl Progress for Bars {
    fn synthesis(&self, what: &str) -> Box<dyn synth::Observer + '_> {
        Box::new(SweepBar(self.bar(100, what)))
    }
}
