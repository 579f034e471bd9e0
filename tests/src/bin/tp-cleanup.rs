//! Removes what crashed processes of a run left behind and lists anything that is still
//! there (besides iceoryx2's `global_mgmt` file). Prints one JSON line.

use anyhow::Result;
use clap::Parser;
use hippo_proto::transport;
use serde_json::json;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    run_id: String,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let cleaned = transport::cleanup_dead(&args.run_id)?;
    let left: Vec<String> = transport::leftovers(&args.run_id)
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    println!(
        "{}",
        json!({"event": "cleanup", "dead_nodes_cleaned": cleaned, "leftovers": left})
    );
    Ok(())
}
