//! `tdp bench sim`: what the twin costs on this machine — physics steps per second,
//! render time per camera frame, the real-time factor while publishing-rate work runs
//! (1 kHz joint states, both cameras at 10 Hz), and the time to record demos.

use super::stats::percentile;
use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use franka_sim::cell::{fr3_joint_names, Cell};
use franka_sim::config::SimConfig;
use franka_sim::driver;
use franka_sim::sim::Sim;
use franka_sim::tasks::{Episode, TaskKind};

#[derive(Debug, Args)]
pub struct SimBenchArgs {
    /// Simulated seconds for the physics and real-time-factor runs.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Camera sizes to time, e.g. 128x128 640x480.
    #[arg(long, num_args = 1.., default_values_t = ["128x128".to_string(), "640x480".to_string()])]
    camera_sizes: Vec<String>,
    /// Expert demos to record for the recording time (0 = skip); stack1, default config.
    #[arg(long, default_value_t = 40)]
    demos: usize,
}

fn scene(config: &SimConfig, w: u32, h: u32) -> anyhow::Result<Cell> {
    let mut config = config.clone();
    (
        config.cameras.front.width_px,
        config.cameras.front.height_px,
    ) = (w, h);
    (
        config.cameras.wrist.width_px,
        config.cameras.wrist.height_px,
    ) = (w, h);
    let episode = Episode::generate(TaskKind::Stack(1), 0, &config.variations);
    let sim = Sim::new(&config.scene(&episode))?;
    Ok(Cell::new(sim, episode, fr3_joint_names("")))
}

pub fn run(a: SimBenchArgs) -> anyhow::Result<ExitCode> {
    let config = SimConfig::load(None)?;
    let dt = config.physics.timestep_s;
    println!(
        "franka_sim on this machine (timestep {} ms, collision meshes, no shadows)",
        dt * 1e3
    );

    // Physics alone: the arm holding still with a cube on the table.
    let mut cell = scene(&config, 128, 128)?;
    let steps = (a.seconds / dt).round() as usize;
    let t = Instant::now();
    for _ in 0..steps {
        cell.step();
    }
    let physics_s = t.elapsed().as_secs_f64();
    println!(
        "physics: {:.0} steps/s ({:.1} µs per step, {:.0}x real time)",
        steps as f64 / physics_s,
        physics_s / steps as f64 * 1e6,
        a.seconds / physics_s
    );

    // Rendering per camera frame.
    println!(
        "{:<10} {:>22} {:>22}",
        "size", "front rgb+depth p50/p99", "wrist rgb p50/p99"
    );
    for size in &a.camera_sizes {
        let (w, h) = size
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            .ok_or_else(|| anyhow::anyhow!("{size:?}: expected WIDTHxHEIGHT"))?;
        let mut cell = scene(&config, w, h)?;
        let (mut front, mut wrist) = (Vec::new(), Vec::new());
        for k in 0..60 {
            cell.step();
            let t = Instant::now();
            cell.sim.render_front()?;
            let f = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            cell.sim.render_wrist()?;
            let r = t.elapsed().as_secs_f64() * 1e3;
            if k >= 10 {
                front.push(f);
                wrist.push(r);
            }
        }
        front.sort_by(f64::total_cmp);
        wrist.sort_by(f64::total_cmp);
        println!(
            "{:<10} {:>12.2} / {:>6.2} ms {:>12.2} / {:>6.2} ms",
            size,
            percentile(&front, 0.5),
            percentile(&front, 0.99),
            percentile(&wrist, 0.5),
            percentile(&wrist, 0.99)
        );
    }

    // Real-time factor with the node's per-step work: joint-state messages at 1 kHz and
    // both cameras (plus their messages) at 10 Hz, no pacing.
    let mut cell = scene(
        &config,
        config.cameras.front.width_px,
        config.cameras.front.height_px,
    )?;
    let names = fr3_joint_names("");
    let camera_every = (0.1 / dt).round() as usize;
    let t = Instant::now();
    for k in 0..steps {
        cell.step();
        let t_ns = (cell.time_s() * 1e9) as u64;
        let js = driver::arm_joint_state(&cell.sim, &names, t_ns);
        tdp_msgs::cdr::encode(&js)?;
        if k % camera_every == 0 {
            let f = cell.sim.render_front()?;
            let (c, d) = driver::images(&f, driver::FRONT_OPTICAL_FRAME, t_ns);
            tdp_msgs::cdr::encode(&c)?;
            if let Some(d) = d {
                tdp_msgs::cdr::encode(&d)?;
            }
            let w = cell.sim.render_wrist()?;
            tdp_msgs::cdr::encode(&driver::images(&w, driver::WRIST_OPTICAL_FRAME, t_ns).0)?;
        }
    }
    let wall = t.elapsed().as_secs_f64();
    println!(
        "real-time factor with 1 kHz joint states + both {}x{} cameras at 10 Hz: {:.1}x (the node paces to 1x)",
        config.cameras.front.width_px,
        config.cameras.front.height_px,
        a.seconds / wall
    );

    if a.demos > 0 {
        let dir = tempfile::tempdir()?;
        let t = Instant::now();
        let summary = franka_sim::record::record(
            &config,
            TaskKind::Stack(1),
            a.demos,
            0,
            dir.path(),
            |_| {},
        )?;
        let s = t.elapsed().as_secs_f64();
        println!(
            "recording {} stack1 demos (30 Hz cameras {}x{}, 1 kHz joint states): {:.1} s ({:.2} s each), {} kept ({:.0} % expert success)",
            a.demos,
            config.cameras.front.width_px,
            config.cameras.front.height_px,
            s,
            s / a.demos as f64,
            summary.kept,
            100.0 * summary.expert_success_rate
        );
    }
    Ok(ExitCode::SUCCESS)
}
