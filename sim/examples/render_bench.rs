//! Render micro-benchmark (one thread): `cargo run --release -p hippo-sim --example render_bench
//! [-- FRAMES]`. Prints one JSON line per colon (presets 1-3, the real colon) with
//! `render_ms_p50` etc. from `hippo_sim::render::bench_render`; the LAST line is one JSON object
//! summarising all of them.
use hippo_sim::colon::Colon;
use hippo_sim::render::{CameraConfig, bench_render};
use hippo_sim::target::TargetConfig;

fn main() -> anyhow::Result<()> {
    let frames: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2000);
    let mut colons: Vec<Colon> = (1..=3).map(Colon::preset).collect::<Result<_, _>>()?;
    colons.push(Colon::named("vhm", &Default::default())?);
    let (cam, tgt) = (CameraConfig::default(), TargetConfig::default());
    let mut results = Vec::new();
    for c in &colons {
        let b = bench_render(c, &cam, &tgt, frames);
        println!("{}", serde_json::to_string(&b)?);
        results.push(b);
    }
    let worst = results.iter().map(|b| b.render_ms_p50).fold(0.0, f64::max);
    let summary = serde_json::json!({
        "bench": "render",
        "threads": 1,
        "frames_per_colon": frames,
        "render_ms_p50": results[0].render_ms_p50,
        "render_ms_p50_worst_colon": worst,
        "per_colon": results,
    });
    println!("{summary}");
    Ok(())
}
