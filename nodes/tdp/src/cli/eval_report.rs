//! `tdp eval`'s results: per sub-task and per episode success as k/N with 95 % Wilson
//! intervals (the paper's long-horizon table), failure causes, chunk latency and seams;
//! written as results.json, results.md and success.png.

use std::path::Path;
use std::time::Duration;

use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use super::eval_twin::Protocol;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SubTaskOutcome {
    /// "Pick 1st", "Place 1st", ...
    pub label: String,
    pub description: String,
    /// Succeeded, and every earlier sub-task did.
    pub success: bool,
    /// The twin judged it (its gripper event happened) before the episode ended.
    pub judged: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub run: String,
    pub seed: u64,
    /// The run's demonstrations used this seed (only with --allow-training-seeds).
    pub training_seed: bool,
    pub subtasks: Vec<SubTaskOutcome>,
    pub success: bool,
    pub cause: Option<String>,
    pub sim_s: f64,
    pub wall_s: f64,
    pub chunks: u64,
    pub commands: u64,
    pub answered_frames: u64,
    /// Per chunk: newest frame's arrival -> chunk ready in tdp_policy [ms] (wall clock).
    pub latency_ms: Vec<f64>,
    /// Per hand-over: the new chunk's first point against the running spline [rad].
    pub seams_rad: Vec<f64>,
    /// tdp_policy's refusals by kind, from its answers once it was ready.
    pub refusals: std::collections::BTreeMap<String, u64>,
    /// Frames the twin stopped waiting for (lockstep): > 0 means not deterministic.
    pub lockstep_timeouts: usize,
    /// A fingerprint of every commanded trajectory (stamps and positions): equal for
    /// equal episodes.
    pub commands_fingerprint: String,
    /// What the twin's controller commanded, checked by the twin at every physics step
    /// (`/sim/controller_audit`); None if it never reported.
    pub controller_audit: Option<franka_sim::audit::AuditReport>,
    /// Where a failed place left its block (the twin's ground truth when the episode
    /// ended); None when the episode did not fail in a place.
    pub place_miss: Option<PlaceMiss>,
    /// The blocks (colour names) a failed grasp moved instead of its own, a wrong block
    /// picked or pushed: the twin's ground truth when the episode ended against where the
    /// scene put them.
    #[serde(default)]
    pub moved_instead: Vec<String>,
    pub log_dir: String,
}

/// Where the block of a failed place was when the episode ended, from `/sim/objects`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaceMiss {
    /// The block's centre minus its target's (the block it goes on, or the bowl's
    /// centre), in the base frame [m].
    pub dx_m: f64,
    pub dy_m: f64,
    /// How far the block's centre is above where it rests once placed [m]; more than a
    /// centimetre means it is still in the hand (or tilted on an edge).
    pub above_m: f64,
}

impl PlaceMiss {
    pub fn sideways_m(&self) -> f64 {
        self.dx_m.hypot(self.dy_m)
    }

    /// For a failure's cause, in cm.
    pub fn describe(&self) -> String {
        format!(
            "the block ended {:.1} cm from its target sideways (dx {:+.1}, dy {:+.1} cm) and {:.1} cm above its place",
            100.0 * self.sideways_m(),
            100.0 * self.dx_m,
            100.0 * self.dy_m,
            100.0 * self.above_m
        )
    }
}

/// k successes of n: the rate and its 95 % Wilson score interval.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Rate {
    pub k: usize,
    pub n: usize,
    pub rate: f64,
    pub low: f64,
    pub high: f64,
}

impl Rate {
    pub fn new(k: usize, n: usize) -> Self {
        let (low, high) = wilson(k, n);
        Self {
            k,
            n,
            rate: if n == 0 { 0.0 } else { k as f64 / n as f64 },
            low,
            high,
        }
    }
}

/// The 95 % Wilson score interval of k successes in n trials.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denominator = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denominator;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denominator;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The `p` quantile (0..=1) of the finite values of `v`, `None` when there are none.
fn percentile(v: &[f64], q: f64) -> Option<f64> {
    Some(super::stats::percentile(v, q)).filter(|x| x.is_finite())
}

#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub run: String,
    /// Per sub-task in order, then "Complete".
    pub subtasks: Vec<(String, Rate)>,
    pub complete: Rate,
    pub latency_ms_p50: Option<f64>,
    pub latency_ms_p99: Option<f64>,
    pub seam_rad_p50: Option<f64>,
    pub seam_rad_max: Option<f64>,
    pub chunks: u64,
    pub lockstep_timeouts: usize,
    /// The twin's controller audit over all episodes: physics steps with a violation,
    /// and the peak |velocity| and |acceleration| as a share of their limits.
    pub audit_violations: u64,
    pub audit_episodes: usize,
    /// Trajectories the twin's controller dropped because the arm lagged them (path
    /// tolerance), over all episodes.
    pub path_aborts: u64,
    pub peak_velocity_ratio: f64,
    pub peak_acceleration_ratio: f64,
    pub failures: Vec<(u64, String)>,
    /// Failed places: how many, and the medians of their sideways miss and height [m].
    pub place_misses: usize,
    pub place_miss_sideways_m_p50: Option<f64>,
    pub place_miss_above_m_p50: Option<f64>,
    /// Failed grasps that moved another block instead.
    pub wrong_blocks_moved: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub protocol: Protocol,
    pub wall_s: f64,
    pub runs: Vec<RunSummary>,
    pub episodes: Vec<EpisodeResult>,
}

impl Report {
    pub fn new(
        protocol: Protocol,
        labels: &[String],
        episodes: Vec<EpisodeResult>,
        wall: Duration,
    ) -> Self {
        let mut names: Vec<String> = Vec::new();
        for e in &episodes {
            if !names.contains(&e.run) {
                names.push(e.run.clone());
            }
        }
        let runs = names
            .iter()
            .map(|name| {
                let mine: Vec<&EpisodeResult> =
                    episodes.iter().filter(|e| &e.run == name).collect();
                let n = mine.len();
                let subtasks = labels
                    .iter()
                    .enumerate()
                    .map(|(i, l)| {
                        let k = mine
                            .iter()
                            .filter(|e| e.subtasks.get(i).is_some_and(|s| s.success))
                            .count();
                        (l.clone(), Rate::new(k, n))
                    })
                    .collect();
                let latency: Vec<f64> = mine.iter().flat_map(|e| e.latency_ms.clone()).collect();
                let seams: Vec<f64> = mine.iter().flat_map(|e| e.seams_rad.clone()).collect();
                let misses: Vec<PlaceMiss> = mine.iter().filter_map(|e| e.place_miss).collect();
                let sideways: Vec<f64> = misses.iter().map(PlaceMiss::sideways_m).collect();
                let above: Vec<f64> = misses.iter().map(|m| m.above_m).collect();
                let audits: Vec<&franka_sim::audit::AuditReport> = mine
                    .iter()
                    .filter_map(|e| e.controller_audit.as_ref())
                    .collect();
                RunSummary {
                    run: name.clone(),
                    subtasks,
                    complete: Rate::new(mine.iter().filter(|e| e.success).count(), n),
                    latency_ms_p50: percentile(&latency, 0.5),
                    latency_ms_p99: percentile(&latency, 0.99),
                    seam_rad_p50: percentile(&seams, 0.5),
                    seam_rad_max: percentile(&seams, 1.0),
                    chunks: mine.iter().map(|e| e.chunks).sum(),
                    lockstep_timeouts: mine.iter().map(|e| e.lockstep_timeouts).sum(),
                    audit_violations: audits.iter().map(|a| a.violations).sum(),
                    audit_episodes: audits.len(),
                    path_aborts: audits.iter().map(|a| a.path_aborts).sum(),
                    peak_velocity_ratio: audits
                        .iter()
                        .map(|a| a.peak_velocity_ratio)
                        .fold(0.0, f64::max),
                    peak_acceleration_ratio: audits
                        .iter()
                        .map(|a| a.peak_acceleration_ratio)
                        .fold(0.0, f64::max),
                    failures: mine
                        .iter()
                        .filter_map(|e| e.cause.clone().map(|c| (e.seed, c)))
                        .collect(),
                    place_misses: misses.len(),
                    place_miss_sideways_m_p50: percentile(&sideways, 0.5),
                    place_miss_above_m_p50: percentile(&above, 0.5),
                    wrong_blocks_moved: mine.iter().filter(|e| !e.moved_instead.is_empty()).count(),
                }
            })
            .collect();
        Self {
            protocol,
            wall_s: wall.as_secs_f64(),
            runs,
            episodes,
        }
    }

    pub fn markdown(&self) -> String {
        let p = &self.protocol;
        let mut s = String::new();
        let first = p.seeds.first().copied().unwrap_or(0);
        let last = p.seeds.last().copied().unwrap_or(0);
        s.push_str(&format!(
            "## tdp eval: {} ({}), seeds {first}..={last}\n\n",
            p.task,
            match p.perturb_cells {
                Some(n) => format!("perturbed planner: {n} cell(s) of waypoint error, not a VLM"),
                None => format!("{:?} planner", p.planner).to_lowercase(),
            }
        ));
        s.push_str(&format!(
            "{} episodes per run, {} s sim-time limit each, {}; camera noise sigma {}{}{}. Wall time {:.0} s.\n\n",
            p.seeds.len(),
            p.time_limit_s,
            if p.lockstep {
                format!("lockstep (deterministic), {:.0} ms inference latency charged", p.latency_ms)
            } else {
                "real time (outcomes depend on machine load)".into()
            },
            p.noise_sigma,
            if p.variations.is_empty() {
                String::new()
            } else {
                format!(", variations {}", p.variations.join(", "))
            },
            p.noise_scale
                .map(|x| format!(", diffusion noise scale {x}"))
                .unwrap_or_default()
                + &p
                    .policy_params
                    .iter()
                    .map(|x| format!(", tdp_policy {x}"))
                    .collect::<String>()
                + &p
                    .run_sim_params
                    .iter()
                    .flat_map(|(run, xs)| xs.iter().map(move |x| format!(", {run}: franka_sim {x} (its demos')")))
                    .collect::<String>()
                + &p
                    .sim_params
                    .iter()
                    .map(|x| format!(", franka_sim {x}"))
                    .collect::<String>(),
            self.wall_s
        ));
        let labels: Vec<String> = self
            .runs
            .first()
            .map(|r| r.subtasks.iter().map(|(l, _)| l.clone()).collect())
            .unwrap_or_default();
        s.push_str("| run |");
        for l in &labels {
            s.push_str(&format!(" {l} |"));
        }
        s.push_str(" Complete | chunk ms p50 / p99 | seam rad p50 / max |\n|---|");
        for _ in &labels {
            s.push_str("---|");
        }
        s.push_str("---|---|---|\n");
        let cell = |r: &Rate| {
            format!(
                "{}/{} = {:.2} [{:.2}, {:.2}]",
                r.k, r.n, r.rate, r.low, r.high
            )
        };
        let opt = |x: Option<f64>, d: usize| x.map(|v| format!("{v:.d$}")).unwrap_or("-".into());
        for r in &self.runs {
            s.push_str(&format!("| {} |", r.run));
            for (_, rate) in &r.subtasks {
                s.push_str(&format!(" {} |", cell(rate)));
            }
            s.push_str(&format!(
                " {} | {} / {} | {} / {} |\n",
                cell(&r.complete),
                opt(r.latency_ms_p50, 1),
                opt(r.latency_ms_p99, 1),
                opt(r.seam_rad_p50, 3),
                opt(r.seam_rad_max, 3)
            ));
        }
        s.push_str("\nSuccess as k/N = rate [95 % Wilson interval]; a sub-task counts only if every earlier one succeeded.\n");
        for r in &self.runs {
            s.push_str(&format!(
                "\n{}: the twin's controller audit (every physics step, {} of {} episodes reported): {} violations; peak velocity {:.2} and acceleration {:.2} of their limits; {} trajectories dropped by the controller's path tolerance (the arm pushed against something).\n",
                r.run,
                r.audit_episodes,
                r.complete.n,
                r.audit_violations,
                r.peak_velocity_ratio,
                r.peak_acceleration_ratio,
                r.path_aborts
            ));
            if r.lockstep_timeouts > 0 {
                s.push_str(&format!(
                    "\n**{}: {} lockstep timeouts** (the twin went on without the policy's answer): those episodes are not deterministic.\n",
                    r.run, r.lockstep_timeouts
                ));
            }
            if let (Some(side), Some(above)) =
                (r.place_miss_sideways_m_p50, r.place_miss_above_m_p50)
            {
                s.push_str(&format!(
                    "\n{}: {} failed places; when the episode ended, their blocks were a median {:.1} cm from the target sideways and {:.1} cm above their place (the twin's ground truth).\n",
                    r.run,
                    r.place_misses,
                    100.0 * side,
                    100.0 * above
                ));
            }
            if r.wrong_blocks_moved > 0 {
                s.push_str(&format!(
                    "\n{}: {} failed grasps moved another block instead (picked or pushed the wrong one).\n",
                    r.run, r.wrong_blocks_moved
                ));
            }
            if !r.failures.is_empty() {
                s.push_str(&format!("\nFailures of {}:\n", r.run));
                for (seed, cause) in &r.failures {
                    s.push_str(&format!("- seed {seed}: {cause}\n"));
                }
            }
        }
        s
    }

    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        std::fs::write(
            dir.join("results.json"),
            serde_json::to_string_pretty(self)?,
        )?;
        std::fs::write(dir.join("results.md"), self.markdown())?;
        self.plot()
            .save(dir.join("success.png"))
            .map_err(|e| anyhow::anyhow!("success.png: {e}"))?;
        Ok(())
    }

    /// Bars per sub-task and "Complete", one colour per run, with the Wilson intervals.
    fn plot(&self) -> RgbImage {
        let groups: Vec<String> = self
            .runs
            .first()
            .map(|r| {
                r.subtasks
                    .iter()
                    .map(|(l, _)| l.clone())
                    .chain(["Complete".to_string()])
                    .collect()
            })
            .unwrap_or_default();
        let series: Vec<(String, Vec<Option<Bar>>)> = self
            .runs
            .iter()
            .map(|run| {
                let bars = run
                    .subtasks
                    .iter()
                    .map(|(_, r)| r)
                    .chain([&run.complete])
                    .map(|r| Some(Bar::of_rate(r)))
                    .collect();
                (run.run.clone(), bars)
            })
            .collect();
        let title = format!(
            "{}: success (95% Wilson intervals), {} episodes",
            self.protocol.task,
            self.protocol.seeds.len()
        );
        bar_chart(&title, &groups, &series, 1.0)
    }
}

/// One bar of [`bar_chart`]: its height, its whisker and an optional label above it.
#[derive(Debug, Clone)]
pub struct Bar {
    pub value: f64,
    pub low: f64,
    pub high: f64,
    pub label: Option<String>,
}

impl Bar {
    pub fn of_rate(r: &Rate) -> Self {
        Self {
            value: r.rate,
            low: r.low,
            high: r.high,
            label: None,
        }
    }
}

/// Grouped bars with whiskers: one group per `groups` entry, one colour per series (its
/// legend below), y from 0 to `y_max` (values above are clipped). A `None` bar is left
/// out (shown as "n/a").
pub fn bar_chart(
    title: &str,
    groups: &[String],
    series: &[(String, Vec<Option<Bar>>)],
    y_max: f64,
) -> RgbImage {
    const PALETTE: [[u8; 3]; 4] = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40]];
    let group_w = 130u32;
    let (left, bottom, top) = (50u32, 300u32, 40u32);
    let legend_h = 12 * series.len() as u32;
    let longest_legend = series.iter().map(|(n, _)| n.len()).max().unwrap_or(0) as u32;
    let w = (120 + group_w * groups.len() as u32)
        .max(left + 40 + 8 * longest_legend)
        .max(left + 20 + 8 * title.len() as u32);
    let h = bottom + 34 + legend_h;
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let y_of = |v: f64| {
        let f = (v / y_max).clamp(0.0, 1.0);
        (bottom as f64 - f * (bottom - top) as f64) as u32
    };
    // Grid lines every quarter (every half above 1.5).
    let step = if y_max > 1.5 { 0.5 } else { 0.25 };
    for tick in 0..=(y_max / step).round() as u32 {
        let v = step * f64::from(tick);
        let y = y_of(v);
        for x in left..w - 10 {
            img.put_pixel(x, y, Rgb([220, 220, 220]));
        }
        text(
            &mut img,
            8,
            y.saturating_sub(4),
            &format!("{v:.2}"),
            Rgb([80, 80, 80]),
        );
    }
    let n_series = series.len().max(1) as u32;
    let bar_w = ((group_w - 20) / n_series).max(6);
    for (g, label) in groups.iter().enumerate() {
        let x0 = left + 15 + g as u32 * group_w;
        for (s, (_, bars)) in series.iter().enumerate() {
            let xa = x0 + s as u32 * bar_w;
            let Some(bar) = bars.get(g).and_then(Option::as_ref) else {
                text(&mut img, xa, bottom - 10, "n/a", Rgb([120, 120, 120]));
                continue;
            };
            let c = Rgb(PALETTE[s % PALETTE.len()]);
            let y = y_of(bar.value);
            for x in xa..xa + bar_w - 2 {
                for yy in y..bottom {
                    img.put_pixel(x, yy, c);
                }
            }
            // The interval: a black whisker.
            let xm = xa + (bar_w - 2) / 2;
            let (ylo, yhi) = (y_of(bar.low), y_of(bar.high));
            for yy in yhi..=ylo {
                img.put_pixel(xm, yy, Rgb([0, 0, 0]));
            }
            for x in xm.saturating_sub(3)..=xm + 3 {
                img.put_pixel(x, yhi, Rgb([0, 0, 0]));
                img.put_pixel(x, ylo, Rgb([0, 0, 0]));
            }
            if let Some(l) = &bar.label {
                text(
                    &mut img,
                    xa,
                    yhi.saturating_sub(11).max(top - 12),
                    l,
                    Rgb([0, 0, 0]),
                );
            }
        }
        text(&mut img, x0, bottom + 8, label, Rgb([0, 0, 0]));
    }
    for (s, (name, _)) in series.iter().enumerate() {
        let c = Rgb(PALETTE[s % PALETTE.len()]);
        let y = bottom + 26 + 12 * s as u32;
        for x in left..left + 10 {
            for yy in y..y + 8 {
                img.put_pixel(x, yy, c);
            }
        }
        text(&mut img, left + 16, y, name, Rgb([0, 0, 0]));
    }
    text(&mut img, left, 12, title, Rgb([0, 0, 0]));
    img
}

fn text(img: &mut RgbImage, x: u32, y: u32, s: &str, c: Rgb<u8>) {
    tdp_vision::draw::text(img, i64::from(x), i64::from(y), s, 1, c.0);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_intervals_match_published_values() {
        // Wilson (1927) / Newcombe (1998) Table I: 81/263 -> 0.2553..0.3662; 0/10 -> 0..0.2775.
        let (lo, hi) = wilson(81, 263);
        assert!(
            (lo - 0.2553).abs() < 5e-4 && (hi - 0.3662).abs() < 5e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 10);
        assert!(lo.abs() < 1e-12 && (hi - 0.2775).abs() < 5e-4, "{lo} {hi}");
        let (lo, hi) = wilson(10, 10);
        assert!(
            (lo - 0.7225).abs() < 5e-4 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
    }
}
