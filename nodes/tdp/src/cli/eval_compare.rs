//! `tdp eval compare`: one sub-task's success across several evaluations of the same
//! runs (a robustness curve: clean, noise levels, variations), relative to the first.
//!
//! It reads each evaluation's per-episode outcomes from its results.json and counts them
//! again on the seeds every evaluation has, so that a 50-seed clean run and a 30-seed
//! noise run compare on the same 30 scenes.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use serde::Deserialize;

use super::eval_report::{bar_chart, Bar, Rate};

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Evaluations as LABEL=DIR (a `tdp eval --out` folder with results.json), the
    /// reference first: e.g. clean=runs/eval/a "sigma 0.32"=runs/eval/b. A LABEL given
    /// again adds that folder's runs to the condition (runs evaluated separately).
    #[arg(required = true, num_args = 2.., value_name = "LABEL=DIR")]
    conditions: Vec<String>,
    /// The outcome compared: a sub-task label of results.md ("Pick 1st", "Place 1st",
    /// ...) or "Complete".
    #[arg(long, default_value = "Pick 1st")]
    metric: String,
    /// Show a run under another name: RUN=NAME, RUN as results.md names it (the run
    /// folder's name), e.g. stack1_tdp=TDP. Repeatable; runs of different conditions
    /// shown under one name are one series (a training's snapshots, one per condition).
    #[arg(long = "name", value_name = "RUN=NAME")]
    names: Vec<String>,
    /// Write the bar chart here (PNG): per condition and run, the rate relative to the
    /// reference, the whisker its Wilson interval scaled likewise, k/N above each bar.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Bars of the rates themselves (0 to 1) instead of relative to the reference: for
    /// conditions that are not departures from a reference, e.g. training steps.
    #[arg(long)]
    absolute: bool,
}

#[derive(Debug, Args)]
pub struct SelectArgs {
    /// A `tdp eval --out` folder of several runs evaluated on the same seeds, e.g. a
    /// training's snapshots on validation seeds (`--seed 200000`): not the seeds the
    /// chosen run is then reported on, or the choice peeks at its test.
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// The outcome chosen by: "Complete" or a sub-task label of results.md ("Pick 1st").
    #[arg(long, default_value = "Complete")]
    metric: String,
}

/// What a bar of the chart shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// The rate divided by the run's rate under the first condition.
    RelativeToFirst,
    /// The rate.
    Absolute,
}

/// What compare needs of a results.json (`eval_report::Report`).
#[derive(Debug, Deserialize)]
struct Results {
    protocol: ResultsProtocol,
    episodes: Vec<ResultsEpisode>,
}

#[derive(Debug, Deserialize)]
struct ResultsProtocol {
    task: String,
}

#[derive(Debug, Deserialize)]
struct ResultsEpisode {
    run: String,
    seed: u64,
    subtasks: Vec<ResultsSubTask>,
    success: bool,
}

#[derive(Debug, Deserialize)]
struct ResultsSubTask {
    label: String,
    success: bool,
}

impl ResultsEpisode {
    fn succeeded(&self, metric: &str) -> Option<bool> {
        if metric == "Complete" {
            return Some(self.success);
        }
        self.subtasks
            .iter()
            .find(|s| s.label == metric)
            .map(|s| s.success)
    }
}

/// One condition's evaluation.
struct Condition {
    label: String,
    dir: PathBuf,
    results: Results,
}

/// The comparison: per run as shown (in order of first appearance), per condition, its
/// rate on the common seeds (None: the run was not evaluated under that condition).
#[derive(Debug)]
pub struct Comparison {
    pub task: String,
    pub metric: String,
    pub seeds: Vec<u64>,
    pub conditions: Vec<String>,
    pub runs: Vec<(String, Vec<Option<Rate>>)>,
}

impl Comparison {
    /// `rate / reference rate` of run `r` under condition `c` (None when either is
    /// missing or the reference is 0).
    pub fn relative(&self, r: usize, c: usize) -> Option<f64> {
        let rates = &self.runs[r].1;
        let reference = rates.first().copied().flatten()?;
        let rate = rates.get(c).copied().flatten()?;
        (reference.rate > 0.0).then(|| rate.rate / reference.rate)
    }

    /// The run with the most successes under the first condition; a tie goes to the run
    /// listed first (for a training's snapshots evaluated in order: the fewest steps).
    pub fn best(&self) -> Option<(&str, Rate)> {
        let mut best: Option<(&str, Rate)> = None;
        for (run, rates) in &self.runs {
            let Some(rate) = rates.first().copied().flatten() else {
                continue;
            };
            if best.is_none_or(|(_, b)| rate.k > b.k) {
                best = Some((run, rate));
            }
        }
        best
    }

    pub fn markdown(&self) -> String {
        let mut s = format!(
            "{}: {} on the {} seeds every evaluation has ({}..={}); relative to {}\n\n",
            self.task,
            self.metric,
            self.seeds.len(),
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0),
            self.conditions.first().map_or("", String::as_str),
        );
        s.push_str("| condition |");
        for (run, _) in &self.runs {
            s.push_str(&format!(" {run} | relative |"));
        }
        s.push_str("\n|---|");
        s.push_str(&"---|---|".repeat(self.runs.len()));
        s.push('\n');
        for (c, label) in self.conditions.iter().enumerate() {
            s.push_str(&format!("| {label} |"));
            for (r, (_, rates)) in self.runs.iter().enumerate() {
                match rates[c] {
                    Some(rate) => s.push_str(&format!(
                        " {}/{} = {:.2} [{:.2}, {:.2}] | {} |",
                        rate.k,
                        rate.n,
                        rate.rate,
                        rate.low,
                        rate.high,
                        self.relative(r, c)
                            .map_or("n/a".to_string(), |x| format!("{x:.2}"))
                    )),
                    None => s.push_str(" not evaluated | |"),
                }
            }
            s.push('\n');
        }
        s
    }

    /// Per run, per condition: its bar at `scale` (None where it was not evaluated, or
    /// relative to a reference of 0).
    pub fn series(&self, scale: Scale) -> Vec<(String, Vec<Option<Bar>>)> {
        self.runs
            .iter()
            .map(|(name, rates)| {
                let reference = match scale {
                    Scale::RelativeToFirst => rates.first().copied().flatten().map(|x| x.rate),
                    Scale::Absolute => Some(1.0),
                };
                let bars = rates
                    .iter()
                    .map(|rate| {
                        let rate = (*rate)?;
                        let divisor = reference.filter(|&x| x > 0.0)?;
                        Some(Bar {
                            value: rate.rate / divisor,
                            low: rate.low / divisor,
                            high: rate.high / divisor,
                            label: Some(format!("{}/{}", rate.k, rate.n)),
                        })
                    })
                    .collect();
                (name.clone(), bars)
            })
            .collect()
    }

    /// Bars of the rate per condition (relative to the first, or absolute), one colour
    /// per run.
    pub fn plot(&self, scale: Scale) -> image::RgbImage {
        let series = self.series(scale);
        let y_max = series
            .iter()
            .flat_map(|(_, bars)| bars.iter().flatten().map(|b| b.high))
            .fold(1.0, f64::max)
            .min(2.0);
        // The axis ends at the next quarter above the highest whisker.
        let y_max = (y_max * 4.0).ceil() / 4.0;
        let title = match scale {
            Scale::RelativeToFirst => format!(
                "{}: {} relative to {} ({} seeds; whiskers: 95% Wilson / reference rate)",
                self.task,
                self.metric,
                self.conditions.first().map_or("", String::as_str),
                self.seeds.len()
            ),
            Scale::Absolute => format!(
                "{}: {} success rate ({} seeds; whiskers: 95% Wilson)",
                self.task,
                self.metric,
                self.seeds.len()
            ),
        };
        bar_chart(&title, &self.conditions, &series, y_max)
    }
}

fn load(spec: &str) -> anyhow::Result<Condition> {
    let (label, dir) = spec.split_once('=').with_context(|| {
        format!("'{spec}': give each evaluation as LABEL=DIR, e.g. clean=runs/eval/stack1")
    })?;
    let dir = PathBuf::from(dir);
    let path = dir.join("results.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{}: no results.json (is {} a finished `tdp eval --out` folder?)",
            path.display(),
            dir.display()
        )
    })?;
    let results: Results = serde_json::from_str(&text)
        .with_context(|| format!("{}: not tdp eval's results", path.display()))?;
    Ok(Condition {
        label: label.to_string(),
        dir,
        results,
    })
}

/// One condition per label, in order of first appearance: the episodes of evaluations
/// given under the same label (each run evaluated on its own) together.
fn merge_same_labels(loaded: Vec<Condition>) -> anyhow::Result<Vec<Condition>> {
    let mut merged: Vec<Condition> = Vec::new();
    for c in loaded {
        let Some(into) = merged.iter_mut().find(|m| m.label == c.label) else {
            merged.push(c);
            continue;
        };
        if c.results.protocol.task != into.results.protocol.task {
            bail!(
                "'{}': {} evaluated {}, {} evaluated {}: one task per comparison",
                c.label,
                c.dir.display(),
                c.results.protocol.task,
                into.dir.display(),
                into.results.protocol.task
            );
        }
        for e in c.results.episodes {
            if into
                .results
                .episodes
                .iter()
                .any(|m| m.run == e.run && m.seed == e.seed)
            {
                bail!(
                    "'{}': run {} seed {} is in {} and in an earlier folder of that label: give each run's evaluation once per condition",
                    c.label,
                    e.run,
                    e.seed,
                    c.dir.display()
                );
            }
            into.results.episodes.push(e);
        }
    }
    Ok(merged)
}

/// Counts `metric` per run and condition on the seeds that every condition evaluated.
fn compare(
    conditions: &[Condition],
    metric: &str,
    names: &[(String, String)],
) -> anyhow::Result<Comparison> {
    let Some(first) = conditions.first() else {
        bail!("nothing to compare");
    };
    let task = &first.results.protocol.task;
    for c in conditions {
        if &c.results.protocol.task != task {
            bail!(
                "{} evaluated {}, {} evaluated {task}: compare evaluations of one task",
                c.dir.display(),
                c.results.protocol.task,
                first.dir.display()
            );
        }
        if let Some(e) = c
            .results
            .episodes
            .iter()
            .find(|e| e.succeeded(metric).is_none())
        {
            let labels: Vec<&str> = e.subtasks.iter().map(|s| s.label.as_str()).collect();
            bail!(
                "{}: no outcome '{metric}' (it has {}, Complete)",
                c.dir.display(),
                labels.join(", ")
            );
        }
    }
    let seeds_of =
        |c: &Condition| -> BTreeSet<u64> { c.results.episodes.iter().map(|e| e.seed).collect() };
    let common = conditions.iter().skip(1).fold(seeds_of(first), |acc, c| {
        acc.intersection(&seeds_of(c)).copied().collect()
    });
    if common.is_empty() {
        bail!(
            "these evaluations share no seed: evaluate them on the same seeds (--seed, --episodes)"
        );
    }
    // A column per shown name: runs shown under one name (--name) are one series across
    // the conditions, e.g. the snapshots of one training, one per condition.
    let shown = |run: &str| -> String {
        names
            .iter()
            .find(|(r, _)| r == run)
            .map_or(run.to_string(), |(_, n)| n.clone())
    };
    let mut columns: Vec<String> = Vec::new();
    for c in conditions {
        let mut runs_here: Vec<&str> = Vec::new();
        for e in &c.results.episodes {
            if !runs_here.contains(&e.run.as_str()) {
                runs_here.push(&e.run);
            }
        }
        for (i, run) in runs_here.iter().enumerate() {
            let column = shown(run);
            if let Some(other) = runs_here[..i].iter().find(|o| shown(o) == column) {
                bail!(
                    "'{}': runs {other} and {run} are both shown as {column}: one run per name and condition (--name)",
                    c.label
                );
            }
            if !columns.contains(&column) {
                columns.push(column);
            }
        }
    }
    let runs = columns
        .into_iter()
        .map(|column| {
            let rates = conditions
                .iter()
                .map(|c| {
                    let mine: Vec<&ResultsEpisode> = c
                        .results
                        .episodes
                        .iter()
                        .filter(|e| shown(&e.run) == column && common.contains(&e.seed))
                        .collect();
                    (!mine.is_empty()).then(|| {
                        let k = mine
                            .iter()
                            .filter(|e| e.succeeded(metric) == Some(true))
                            .count();
                        Rate::new(k, mine.len())
                    })
                })
                .collect();
            (column, rates)
        })
        .collect();
    Ok(Comparison {
        task: task.clone(),
        metric: metric.to_string(),
        seeds: common.into_iter().collect(),
        conditions: conditions.iter().map(|c| c.label.clone()).collect(),
        runs,
    })
}

pub fn run(a: CompareArgs) -> anyhow::Result<()> {
    let conditions = merge_same_labels(
        a.conditions
            .iter()
            .map(|s| load(s))
            .collect::<anyhow::Result<Vec<_>>>()?,
    )?;
    let names = a
        .names
        .iter()
        .map(|s| {
            s.split_once('=')
                .map(|(r, n)| (r.to_string(), n.to_string()))
                .with_context(|| format!("--name '{s}': give RUN=NAME, e.g. stack1_tdp=TDP"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let comparison = compare(&conditions, &a.metric, &names)?;
    print!("{}", comparison.markdown());
    if let Some(path) = &a.plot {
        let scale = if a.absolute {
            Scale::Absolute
        } else {
            Scale::RelativeToFirst
        };
        write_png(&comparison, scale, path)?;
        println!("\nplot: {}", path.display());
    }
    Ok(())
}

/// `tdp eval select`: the ranking on stderr, the chosen run's name alone on stdout.
pub fn select(a: SelectArgs) -> anyhow::Result<()> {
    let condition = load(&format!("selection={}", a.dir.display()))?;
    let comparison = compare(std::slice::from_ref(&condition), &a.metric, &[])?;
    let (run, rate) = comparison.best().with_context(|| {
        format!(
            "{}: no run evaluated: nothing to choose from",
            a.dir.display()
        )
    })?;
    eprintln!(
        "{}: {} on seeds {}..={}\n\n| run | {} |\n|---|---|",
        comparison.task,
        comparison.metric,
        comparison.seeds.first().copied().unwrap_or(0),
        comparison.seeds.last().copied().unwrap_or(0),
        comparison.metric
    );
    for (name, rates) in &comparison.runs {
        if let Some(r) = rates.first().copied().flatten() {
            let mark = if name == run { " (selected)" } else { "" };
            eprintln!(
                "| {name}{mark} | {}/{} = {:.2} [{:.2}, {:.2}] |",
                r.k, r.n, r.rate, r.low, r.high
            );
        }
    }
    eprintln!(
        "\nselected by {}: {run} ({}/{})",
        comparison.metric, rate.k, rate.n
    );
    println!("{run}");
    Ok(())
}

fn write_png(c: &Comparison, scale: Scale, path: &Path) -> anyhow::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    c.plot(scale)
        .save(path)
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(run: &str, seed: u64, pick: bool, complete: bool) -> ResultsEpisode {
        ResultsEpisode {
            run: run.into(),
            seed,
            subtasks: vec![
                ResultsSubTask {
                    label: "Pick 1st".into(),
                    success: pick,
                },
                ResultsSubTask {
                    label: "Place 1st".into(),
                    success: complete,
                },
            ],
            success: complete,
        }
    }

    fn condition(label: &str, episodes: Vec<ResultsEpisode>) -> Condition {
        Condition {
            label: label.into(),
            dir: PathBuf::from(label),
            results: Results {
                protocol: ResultsProtocol {
                    task: "stack1".into(),
                },
                episodes,
            },
        }
    }

    #[test]
    fn rates_are_counted_on_the_seeds_every_evaluation_has() {
        // Clean: 4 seeds, the last one only here; noise: seeds 0-2.
        let clean = condition(
            "clean",
            vec![
                episode("tdp", 0, true, true),
                episode("tdp", 1, true, false),
                episode("tdp", 2, false, false),
                episode("tdp", 3, true, false),
                episode("dp", 0, true, false),
                episode("dp", 1, true, false),
                episode("dp", 2, true, false),
            ],
        );
        let noise = condition(
            "noise",
            vec![
                episode("tdp", 0, true, false),
                episode("tdp", 1, false, false),
                episode("tdp", 2, false, false),
                episode("dp", 0, true, false),
                episode("dp", 1, true, false),
                episode("dp", 2, false, false),
            ],
        );
        let names = [("tdp".to_string(), "TDP".to_string())];
        let c = compare(&[clean, noise], "Pick 1st", &names).unwrap();
        assert_eq!(c.seeds, vec![0, 1, 2]);
        assert_eq!(c.runs[0].0, "TDP");
        assert_eq!(c.runs[1].0, "dp");
        let k = |r: usize, i: usize| c.runs[r].1[i].map(|x| (x.k, x.n));
        // Seed 3 of the clean run does not count.
        assert_eq!(k(0, 0), Some((2, 3)));
        assert_eq!(k(0, 1), Some((1, 3)));
        assert_eq!(k(1, 0), Some((3, 3)));
        assert_eq!(k(1, 1), Some((2, 3)));
        assert!((c.relative(0, 1).unwrap() - 0.5).abs() < 1e-12);
        assert!((c.relative(1, 1).unwrap() - 2.0 / 3.0).abs() < 1e-12);
        let md = c.markdown();
        assert!(md.contains("| noise | 1/3 = 0.33"), "{md}");
        let img = c.plot(Scale::RelativeToFirst);
        assert!(img.width() > 200 && img.height() > 300);
        // TDP under noise (1/3): half its clean rate (2/3) relative, 1/3 absolute.
        let bar = |scale| c.series(scale)[0].1[1].as_ref().map(|b| (b.value, b.high));
        let (relative, relative_high) = bar(Scale::RelativeToFirst).unwrap();
        let (absolute, absolute_high) = bar(Scale::Absolute).unwrap();
        assert!((relative - 0.5).abs() < 1e-12 && (absolute - 1.0 / 3.0).abs() < 1e-12);
        assert!((relative_high - 1.5 * absolute_high).abs() < 1e-12);
        let complete = compare(
            &[
                condition("a", vec![episode("tdp", 0, true, true)]),
                condition("b", vec![episode("tdp", 0, true, false)]),
            ],
            "Complete",
            &[],
        )
        .unwrap();
        assert_eq!(complete.relative(0, 1), Some(0.0));
    }

    #[test]
    fn the_run_with_most_successes_is_selected_and_a_tie_goes_to_the_first() {
        let validation = condition(
            "validation",
            vec![
                episode("step_2000", 0, true, false),
                episode("step_2000", 1, true, true),
                episode("step_4000", 0, true, true),
                episode("step_4000", 1, true, true),
                episode("step_6000", 0, true, true),
                episode("step_6000", 1, true, true),
                episode("step_8000", 0, true, true),
                episode("step_8000", 1, false, false),
            ],
        );
        let c = compare(std::slice::from_ref(&validation), "Complete", &[]).unwrap();
        let (run, rate) = c.best().unwrap();
        assert_eq!((run, rate.k, rate.n), ("step_4000", 2, 2));
        // By Pick, 2000, 4000 and 6000 tie: the first listed wins.
        let by_pick = compare(&[validation], "Pick 1st", &[]).unwrap();
        assert_eq!(by_pick.best().map(|(r, _)| r), Some("step_2000"));
    }

    #[test]
    fn a_label_given_twice_holds_both_folders_runs() {
        let merged = merge_same_labels(vec![
            condition("clean", vec![episode("tdp", 0, true, true)]),
            condition("noise", vec![episode("tdp", 0, false, false)]),
            condition("clean", vec![episode("dp", 0, false, false)]),
            condition("noise", vec![episode("dp", 0, true, false)]),
        ])
        .unwrap();
        let labels: Vec<&str> = merged.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(labels, ["clean", "noise"]);
        let c = compare(&merged, "Pick 1st", &[]).unwrap();
        let k = |r: usize, i: usize| c.runs[r].1[i].map(|x| (x.k, x.n));
        assert_eq!(
            (c.runs[0].0.as_str(), k(0, 0), k(0, 1)),
            ("tdp", Some((1, 1)), Some((0, 1)))
        );
        assert_eq!(
            (c.runs[1].0.as_str(), k(1, 0), k(1, 1)),
            ("dp", Some((0, 1)), Some((1, 1)))
        );
        // The same run twice under one label is ambiguous.
        let err = merge_same_labels(vec![
            condition("clean", vec![episode("tdp", 0, true, true)]),
            condition("clean", vec![episode("tdp", 0, false, false)]),
        ])
        .map(|_| ())
        .unwrap_err();
        assert!(err.to_string().contains("run tdp seed 0"), "{err}");
    }

    /// A training's snapshots, each evaluated on its own: one series per shown name.
    #[test]
    fn runs_shown_under_one_name_are_one_series() {
        let steps = |step: &str, tdp_pick: bool, dp_pick: bool| {
            condition(
                step,
                vec![
                    episode(&format!("tdp_step_{step}"), 0, tdp_pick, false),
                    episode(&format!("dp_step_{step}"), 0, dp_pick, false),
                ],
            )
        };
        let names: Vec<(String, String)> = ["2000", "4000"]
            .iter()
            .flat_map(|s| {
                [
                    (format!("tdp_step_{s}"), "TDP".to_string()),
                    (format!("dp_step_{s}"), "DP".to_string()),
                ]
            })
            .collect();
        let c = compare(
            &[steps("2000", false, true), steps("4000", true, true)],
            "Pick 1st",
            &names,
        )
        .unwrap();
        let series: Vec<(&str, Vec<Option<usize>>)> = c
            .runs
            .iter()
            .map(|(n, rates)| (n.as_str(), rates.iter().map(|r| r.map(|x| x.k)).collect()))
            .collect();
        assert_eq!(
            series,
            [
                ("TDP", vec![Some(0), Some(1)]),
                ("DP", vec![Some(1), Some(1)])
            ]
        );
        // Two runs of one condition under one name cannot share a column.
        let both = vec![
            ("tdp_step_2000".into(), "X".into()),
            ("dp_step_2000".into(), "X".into()),
        ];
        let e = compare(&[steps("2000", true, true)], "Pick 1st", &both)
            .unwrap_err()
            .to_string();
        assert!(e.contains("both shown as X"), "{e}");
    }

    #[test]
    fn a_missing_outcome_or_disjoint_seeds_say_what_to_fix() {
        let a = condition("a", vec![episode("tdp", 0, true, true)]);
        let b = condition("b", vec![episode("tdp", 5, true, true)]);
        let e = compare(&[a, b], "Pick 1st", &[]).unwrap_err().to_string();
        assert!(e.contains("share no seed"), "{e}");
        let a = condition("a", vec![episode("tdp", 0, true, true)]);
        let b = condition("b", vec![episode("tdp", 0, true, true)]);
        let e = compare(&[a, b], "Pick 2nd", &[]).unwrap_err().to_string();
        assert!(
            e.contains("no outcome 'Pick 2nd'") && e.contains("Pick 1st, Place 1st"),
            "{e}"
        );
        let mut other = condition("c", vec![episode("tdp", 0, true, true)]);
        other.results.protocol.task = "bowl1".into();
        let a = condition("a", vec![episode("tdp", 0, true, true)]);
        let e = compare(&[a, other], "Pick 1st", &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("one task"), "{e}");
    }
}
