//! `tdp bench all`: every benchmark in one command, one JSON of figures, and the check
//! that no figure got worse against its yardstick than a committed baseline says.
//!
//! A figure is compared as a ratio to the yardstick measured in the same run (PyTorch
//! for the policy, the Python reader for bags, Cyclone DDS for DDS), never as an absolute
//! time: the ratio carries over between machines, a millisecond does not.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use serde::{Deserialize, Serialize};

/// One figure of a benchmark and the yardstick's figure for the same job, same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// What is measured, e.g. `policy chunk p50 [models/stack1_tdp_cpu]`.
    pub name: String,
    /// Unit of `ours` and `yardstick` (`ms`, `MB/s`).
    pub unit: String,
    pub ours: f64,
    pub yardstick: Option<f64>,
    /// What the yardstick is, e.g. `PyTorch eager, same weights`.
    pub yardstick_name: Option<String>,
    /// A smaller figure is better (times), or a larger one (throughput).
    pub lower_is_better: bool,
}

impl Figure {
    /// A figure with no yardstick (reported, never gated).
    pub fn alone(name: impl Into<String>, unit: &str, ours: f64, lower_is_better: bool) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
            ours,
            yardstick: None,
            yardstick_name: None,
            lower_is_better,
        }
    }

    /// A figure beside its yardstick's.
    pub fn against(
        name: impl Into<String>,
        unit: &str,
        ours: f64,
        yardstick: f64,
        yardstick_name: &str,
        lower_is_better: bool,
    ) -> Self {
        Self {
            yardstick: Some(yardstick),
            yardstick_name: Some(yardstick_name.into()),
            ..Self::alone(name, unit, ours, lower_is_better)
        }
    }

    /// How many times the yardstick's cost ours is: 0.5 = twice as good, 2 = half as
    /// good, whichever way the unit points. `None` without a (finite, non-zero) yardstick.
    pub fn cost_ratio(&self) -> Option<f64> {
        let y = self.yardstick?;
        let r = if self.lower_is_better {
            self.ours / y
        } else {
            y / self.ours
        };
        (r.is_finite() && r > 0.0).then_some(r)
    }
}

/// `--figures FILE` on a benchmark: also write its figures as JSON.
#[derive(Debug, Clone, Default, Args)]
pub struct FiguresOut {
    /// Also write this benchmark's figures to FILE as JSON (what `tdp bench all` reads).
    #[arg(long, value_name = "FILE")]
    pub figures: Option<PathBuf>,
}

impl FiguresOut {
    pub fn write(&self, figures: &[Figure]) -> anyhow::Result<()> {
        if let Some(path) = &self.figures {
            std::fs::write(path, serde_json::to_string_pretty(figures)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }
}

#[derive(Debug, Args)]
pub struct AllArgs {
    /// Short runs of every benchmark (a few minutes in all), for CI.
    #[arg(long)]
    quick: bool,
    /// Where the figures go (one JSON: every figure, its yardstick and their ratio).
    #[arg(long, default_value = "target/bench/all.json")]
    out: PathBuf,
    /// A committed `--out` file to compare with: fail when a figure's ratio to its
    /// yardstick is worse than the baseline's by more than --margin.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// How much worse a ratio may get before it fails (1.0: twice the baseline's cost
    /// relative to the yardstick). Quick runs on a 2-core machine moved the policy's
    /// ratio from 0.33 to 0.52 between two runs, so the gate catches gross regressions
    /// (a lost optimisation, an allocation per step), not 10 %.
    #[arg(long, default_value_t = 1.0)]
    margin: f64,
}

/// What `all` writes.
#[derive(Debug, Serialize, Deserialize)]
pub struct AllFigures {
    pub quick: bool,
    pub cpus: usize,
    pub figures: Vec<Figure>,
}

/// The benchmarks `all` runs: name, arguments (quick, full), and whether it needs a
/// private network namespace (DDS).
fn benchmarks(quick: bool) -> Vec<(&'static str, Vec<String>, bool)> {
    let args = |quick_args: &[&str], full_args: &[&str]| -> Vec<String> {
        let chosen = if quick { quick_args } else { full_args };
        chosen.iter().map(|s| s.to_string()).collect()
    };
    vec![
        (
            "bag-echo",
            args(
                &[
                    // Large enough that the reader, not process start-up, is timed.
                    "--size-mb",
                    "200",
                    "--runs",
                    "1",
                    "--bag",
                    "target/bench/images_200mb.mcap",
                ],
                &[],
            ),
            false,
        ),
        (
            "policy",
            args(
                &[
                    "--config",
                    "models/stack1_tdp_cpu/config.yaml",
                    "--iterations",
                    "30",
                    "--warmup",
                    "5",
                    "--train-steps",
                    "1",
                ],
                &["--config", "models/stack1_tdp_cpu/config.yaml"],
            ),
            false,
        ),
        (
            "ingest",
            args(&["--runs", "20", "--stream-s", "2"], &[]),
            false,
        ),
        ("planner", args(&["--runs", "10"], &[]), false),
        ("dds", args(&["--seconds", "3"], &[]), true),
        ("ingest-node", args(&["--seconds", "3"], &[]), true),
        // The deployed node on the CPU recipe's network (an untrained run that holds the
        // ready pose); it fails on any audit violation.
        (
            "policy-node",
            args(
                &["--config", "config/tdp_cpu.yaml", "--seconds", "5"],
                &["--config", "config/tdp_cpu.yaml", "--seconds", "20"],
            ),
            true,
        ),
    ]
}

pub fn all(a: AllArgs) -> anyhow::Result<ExitCode> {
    if !(a.margin >= 0.0 && a.margin.is_finite()) {
        bail!("--margin {} must be a finite number >= 0", a.margin);
    }
    // Read the baseline first: a bad path fails before minutes of benchmarks.
    let baseline: Option<(&Path, AllFigures)> = match &a.baseline {
        Some(p) => Some((
            p,
            serde_json::from_str(
                &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            )
            .with_context(|| format!("{}: not a `tdp bench all` file", p.display()))?,
        )),
        None => None,
    };
    let in_netns = std::env::var("TDP_NETNS").as_deref() == Ok("1");
    let tdp = std::env::current_exe()?;
    let scratch = tempfile::tempdir()?;
    let mut figures = Vec::new();
    for (name, args, needs_netns) in benchmarks(a.quick) {
        if needs_netns && !in_netns {
            eprintln!(
                "tdp bench {name}: skipped (DDS benchmarks run inside ../shared/tools/netns-run)"
            );
            continue;
        }
        let file = scratch.path().join(format!("{name}.json"));
        eprintln!("tdp bench {name} {}", args.join(" "));
        let started = Instant::now();
        let status = Command::new(&tdp)
            .args(["bench", name])
            .args(&args)
            .arg("--figures")
            .arg(&file)
            .status()
            .with_context(|| format!("starting tdp bench {name}"))?;
        if !status.success() {
            bail!("tdp bench {name} failed ({status})");
        }
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("tdp bench {name} wrote no figures"))?;
        let mut got: Vec<Figure> = serde_json::from_str(&text)?;
        eprintln!(
            "tdp bench {name}: {} figures in {:.0} s",
            got.len(),
            started.elapsed().as_secs_f64()
        );
        figures.append(&mut got);
    }
    let result = AllFigures {
        quick: a.quick,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        figures,
    };
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&result)?)
        .with_context(|| format!("writing {}", a.out.display()))?;
    print_table(&result.figures, baseline.as_ref().map(|(_, b)| b));
    println!("figures: {}", a.out.display());
    let Some((baseline_path, baseline)) = baseline else {
        return Ok(ExitCode::SUCCESS);
    };
    let worse = regressions(&result.figures, &baseline.figures, a.margin);
    if worse.is_empty() {
        println!(
            "no ratio worse than {} by more than {:.0} %",
            baseline_path.display(),
            a.margin * 100.0
        );
        Ok(ExitCode::SUCCESS)
    } else {
        for w in &worse {
            eprintln!("REGRESSION: {w}");
        }
        Ok(ExitCode::FAILURE)
    }
}

/// The figures whose cost ratio is worse than the baseline's by more than `margin`.
pub fn regressions(now: &[Figure], baseline: &[Figure], margin: f64) -> Vec<String> {
    now.iter()
        .filter_map(|f| {
            let ratio = f.cost_ratio()?;
            let before = baseline
                .iter()
                .find(|b| b.name == f.name)
                .and_then(Figure::cost_ratio)?;
            (ratio > before * (1.0 + margin)).then(|| {
                format!(
                    "{}: {:.3} x {} (baseline {:.3}; allowed up to {:.3})",
                    f.name,
                    ratio,
                    f.yardstick_name.as_deref().unwrap_or("the yardstick"),
                    before,
                    before * (1.0 + margin)
                )
            })
        })
        .collect()
}

fn print_table(figures: &[Figure], baseline: Option<&AllFigures>) {
    println!(
        "\n{:<58} {:>10} {:>10} {:>8} {:>9}  yardstick",
        "figure", "ours", "yardstick", "ratio", "baseline"
    );
    for f in figures {
        let before = baseline
            .and_then(|b| b.figures.iter().find(|x| x.name == f.name))
            .and_then(Figure::cost_ratio);
        let num = |x: Option<f64>, p: usize| x.map_or("-".to_string(), |v| format!("{v:.p$}"));
        println!(
            "{:<58} {:>10} {:>10} {:>8} {:>9}  {}",
            format!("{} [{}]", f.name, f.unit),
            num(Some(f.ours), 2),
            num(f.yardstick, 2),
            num(f.cost_ratio(), 3),
            num(before, 3),
            f.yardstick_name.as_deref().unwrap_or("")
        );
    }
    println!("ratio: our cost / the yardstick's (time / time, or throughput inverted): below 1 is better");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ratio_worse_than_the_baseline_by_more_than_the_margin_is_a_regression() {
        let chunk = |ours: f64| Figure::against("chunk p50", "ms", ours, 40.0, "PyTorch", true);
        let reads = |ours: f64| Figure::against("read", "MB/s", ours, 100.0, "Python", false);
        let baseline = [chunk(14.0), reads(400.0)];
        // 14 -> 20 ms against 40: ratio 0.35 -> 0.5, +43 %: inside a 50 % margin.
        assert!(regressions(&[chunk(20.0), reads(400.0)], &baseline, 0.5).is_empty());
        // 14 -> 22 ms: +57 %.
        let worse = regressions(&[chunk(22.0)], &baseline, 0.5);
        assert_eq!(worse.len(), 1, "{worse:?}");
        assert!(worse[0].starts_with("chunk p50: 0.550"), "{worse:?}");
        // Throughput counts the other way: 400 -> 250 MB/s is a cost ratio 0.25 -> 0.4.
        assert_eq!(regressions(&[reads(250.0)], &baseline, 0.5).len(), 1);
        assert!(regressions(&[reads(900.0)], &baseline, 0.0).is_empty());
        // No yardstick, or a figure the baseline lacks: never a regression.
        let alone = Figure::alone("top-down p99", "ms", 500.0, true);
        assert!(regressions(&[alone, chunk(14.0)], &[reads(1.0)], 0.0).is_empty());
    }
}
