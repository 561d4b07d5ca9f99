//! cli › progress: the terminal display of a training run — a progress bar (indicatif) with
//! the average reward, ε and the last evaluation, or MATLAB's verbose line per episode; about
//! twenty evaluation lines per run; and the session's notes and warnings on stderr.

use std::io::{IsTerminal as _, Write as _};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use pickplace_rl::aggregate::percent;
use pickplace_rl::config::TrainConfig;
use pickplace_rl::session::{Note, Observer, RunReport};
use pickplace_rl::train::Event;

/// What a [`Progress`] display shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgressMode {
    /// Nothing.
    Quiet,
    /// A progress bar on a terminal (stderr), and about twenty evaluation lines per run.
    Bar,
    /// MATLAB's `Verbose` line for every episode (stdout), and the evaluation lines.
    Verbose,
}

/// The terminal display of a run: a progress bar with the average reward, ε and the last
/// evaluation, or MATLAB's verbose lines; plus about twenty evaluation lines per run.
pub struct Progress {
    mode: ProgressMode,
    bar: Option<ProgressBar>,
    max_episodes: u64,
    last_eval: String,
    evaluations: u64,
    every: u64,
}

impl Progress {
    /// The display of a run of `config` (a bar only when stderr is a terminal).
    pub fn new(config: &TrainConfig, mode: ProgressMode) -> Progress {
        let max_episodes = config.training.max_episodes;
        let bar = (mode == ProgressMode::Bar && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::new(max_episodes);
            bar.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}",
                )
                .expect("a valid template"),
            );
            bar
        });
        let expected_evaluations = config
            .evaluator
            .as_ref()
            .map_or(0, |ev| max_episodes / ev.evaluation_frequency);
        Progress {
            mode,
            bar,
            max_episodes,
            last_eval: String::new(),
            evaluations: 0,
            every: (expected_evaluations / 20).max(1),
        }
    }
}

impl Observer for Progress {
    fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
        match *event {
            Event::Episode { record: r, .. } => {
                if self.mode == ProgressMode::Verbose {
                    writeln!(
                        std::io::stdout(),
                        "Episode: {:>3}/{} | Episode reward: {:>7.2} | Episode steps: {:>4} | Average reward: {:>7.2} | Step Count: {:>6} | Episode Q0: {:>7.2}",
                        r.episode,
                        self.max_episodes,
                        r.reward,
                        r.steps,
                        r.average_reward,
                        r.total_steps,
                        r.q0
                    )?;
                }
                if let Some(bar) = &self.bar {
                    bar.set_position(r.episode);
                    bar.set_message(format!(
                        "avg reward {:.2} | eps {:.3}{}",
                        r.average_reward, r.epsilon, self.last_eval
                    ));
                }
            }
            Event::Evaluation { record: r, .. } => {
                self.evaluations += 1;
                self.last_eval = format!(" | eval success {} %", percent(r.success_rate));
                if self.mode != ProgressMode::Quiet && self.evaluations.is_multiple_of(self.every) {
                    let line = format!(
                        "Evaluation after episode {}: statistic {:.3}, success {} %, mean steps {:.2}",
                        r.episode,
                        r.statistic,
                        percent(r.success_rate),
                        r.mean_steps
                    );
                    match &self.bar {
                        Some(bar) => bar.println(line),
                        None => eprintln!("{line}"),
                    }
                }
            }
            Event::StageEvaluation { record: r, stage } => {
                self.last_eval = format!(
                    " | stage {} eval success {} %",
                    stage + 1,
                    percent(r.success_rate)
                );
            }
            Event::Promoted(p) => {
                if self.mode != ProgressMode::Quiet {
                    let line = format!(
                        "Curriculum: stage {} ({} objects on {} locations, T = {}) after episode \
                         {} (evaluation success {} %)",
                        p.stage + 1,
                        p.objects,
                        p.locations,
                        p.max_steps,
                        p.episode,
                        percent(p.success_rate)
                    );
                    match &self.bar {
                        Some(bar) => bar.println(line),
                        None => eprintln!("{line}"),
                    }
                }
            }
            Event::SaveAgent { .. } | Event::Boundary { .. } => {}
        }
        Ok(())
    }

    fn on_note(&mut self, note: &Note) {
        match &self.bar {
            Some(bar) => bar.println(note.to_string()),
            None => eprintln!("{note}"),
        }
    }

    fn on_finish(&mut self, _report: &RunReport) -> Result<()> {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        Ok(())
    }
}
