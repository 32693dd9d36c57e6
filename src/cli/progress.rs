//! Progress for long work: a bar with ETA per stage on a terminal (indicatif), one line
//! per stage when the output is not a terminal, nothing with `--quiet`.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar of `steps` steps labelled `label`: hidden when `quiet`; when standard error is
/// not a terminal, the label is printed once as a line instead.
pub fn bar(quiet: bool, label: &str, steps: usize) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    if !std::io::stderr().is_terminal() {
        eprintln!("{label} ({steps} step(s))");
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(steps as u64), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} {msg} (ETA {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    bar
}

/// A note for the user, above any bar: suppressed when `quiet`.
pub fn note(quiet: bool, bar: Option<&ProgressBar>, text: &str) {
    if quiet {
        return;
    }
    match bar {
        Some(b) if !b.is_hidden() => b.println(format!("  note: {text}")),
        _ => eprintln!("  note: {text}"),
    }
}

/// Opens a capture, with a bar per video decoded into the frame cache (a capture of
/// videos; nothing is shown for a cached one).
pub fn open_capture(
    quiet: bool,
    root: &std::path::Path,
) -> anyhow::Result<softcap::capture::Capture> {
    let mut current: Option<(std::path::PathBuf, ProgressBar)> = None;
    let capture = softcap::capture::Capture::open_with(root, &mut |video, done, total| {
        if current.as_ref().is_none_or(|(v, _)| v != video) {
            if let Some((_, b)) = current.take() {
                b.finish_and_clear();
            }
            if done >= total {
                return;
            }
            let label = format!("decoding {}", video.display());
            current = Some((video.to_path_buf(), bar(quiet, &label, total)));
        }
        if let Some((_, b)) = &current {
            b.set_position(done as u64);
        }
    })?;
    if let Some((_, b)) = current {
        b.finish_and_clear();
    }
    Ok(capture)
}
