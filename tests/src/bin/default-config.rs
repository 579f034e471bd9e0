//! Prints `deploy/configs/default.toml`: the full run config at its defaults, each key under its
//! field's doc comment.

fn main() -> anyhow::Result<()> {
    print!("{}", hippo_tests::defaults::documented_default_toml()?);
    Ok(())
}
