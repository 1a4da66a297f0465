//! `tdp bench planner`: the planner's pre-processing per trajectory request on a
//! 1280x720 RealSense-sized frame pair (ray-cast scene): top-down view + height map,
//! grid annotation, and PNG encoding of the two prompt images, timed in-process.

use super::stats::percentile;
use std::process::ExitCode;
use std::time::Instant;

use camera_ingest::config::CameraIngestConfig;
use camera_ingest::top_down;
use clap::Args;
use nalgebra::Point3;
use tdp_vision::synthetic::{render, SceneBox};
use tdp_vision::Intrinsics;
use vlm_planner::annotate::{encode_png, prompt_images};
use vlm_planner::config::PlannerConfig;

#[derive(Debug, Args)]
pub struct PlannerArgs {
    /// Timed repetitions (after 3 warm-up runs).
    #[arg(long, default_value_t = 50)]
    runs: usize,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

/// The target for the whole pre-processing [ms].
const TARGET_MS: f64 = 50.0;

pub fn run(a: PlannerArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(a.runs > 0, "--runs must be at least 1");
    let ingest = CameraIngestConfig::embedded().validate()?;
    let planner = PlannerConfig::embedded().validate()?;
    let (w, h) = (1280u32, 720u32);
    // D435 colour at 1280x720: fx ~ fy ~ 910 px.
    let k = Intrinsics::new(910.0, 910.0, 639.5, 359.5, w, h)?;
    let blocks = [
        SceneBox {
            min_in_base: Point3::new(0.47, 0.07, 0.0),
            max_in_base: Point3::new(0.53, 0.13, 0.06),
            color: [200, 30, 30],
        },
        SceneBox {
            min_in_base: Point3::new(0.55, -0.15, 0.0),
            max_in_base: Point3::new(0.62, -0.08, 0.04),
            color: [30, 60, 200],
        },
    ];
    let (rgb, depth) = render(&k, &ingest.base_from_camera, &blocks);
    let start = planner.grid.cell_of(&Point3::new(0.3, 0.0, 0.3));
    let steps = [
        "top-down view + height map (300x300)",
        "grid annotation (1024x768)",
        "PNG encode (raw + annotated)",
        "total",
    ];
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); steps.len()];
    let mut png_bytes = 0;
    for run in 0..a.runs + 3 {
        let t0 = Instant::now();
        let view = top_down(
            &rgb,
            &depth,
            &k,
            &ingest.base_from_camera,
            &ingest.grid,
            ingest.config.topdown.width_px,
            ingest.config.topdown.height_px,
        )?;
        let t1 = Instant::now();
        let images = prompt_images(&view.rgb, &planner.grid, &planner.config.annotation, start);
        let t2 = Instant::now();
        let raw = encode_png(&images.raw);
        let annotated = encode_png(&images.annotated);
        let t3 = Instant::now();
        png_bytes = raw.len() + annotated.len();
        if run >= 3 {
            let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
            for (n, v) in [ms(t0, t1), ms(t1, t2), ms(t2, t3), ms(t0, t3)]
                .into_iter()
                .enumerate()
            {
                times[n].push(v);
            }
        }
    }
    println!(
        "planner pre-processing per trajectory request, 1280x720 rgb8 + depth, one thread, {} runs:",
        a.runs
    );
    println!("{:<40} {:>9} {:>9}", "step", "p50 ms", "p99 ms");
    for (name, t) in steps.iter().zip(times.iter_mut()) {
        t.sort_by(f64::total_cmp);
        println!(
            "{:<40} {:>9.2} {:>9.2}",
            name,
            percentile(t, 0.5),
            percentile(t, 0.99)
        );
    }
    let total_p50 = percentile(&times[3], 0.5);
    a.out.write(&[
        super::bench_all::Figure::alone("planner pre-processing p50", "ms", total_p50, true),
        super::bench_all::Figure::alone(
            "planner pre-processing p99",
            "ms",
            percentile(&times[3], 0.99),
            true,
        ),
    ])?;
    println!(
        "PNG payload {:.0} KiB per request; target <= {TARGET_MS:.0} ms: {}",
        png_bytes as f64 / 1024.0,
        if total_p50 <= TARGET_MS {
            "met (p50)"
        } else {
            "MISSED (p50)"
        }
    );
    Ok(ExitCode::SUCCESS)
}
