//! Prints the full run config at its defaults as TOML (the source of `deploy/configs/default.toml`).

fn main() -> anyhow::Result<()> {
    print!("{}", hippo_tests::defaults::default_toml()?);
    Ok(())
}
