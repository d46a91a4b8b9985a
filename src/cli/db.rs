//! `goniod db`: moving a lab's data between databases and proving the copy identical.

use anyhow::{Context, Result};
use goniod::store::{copy, Locator, Store};

/// `goniod db ...`.
#[derive(clap::Subcommand, Debug)]
pub enum DbCommand {
    /// Copy every scan, segment, run, job, model and report file into an empty database
    /// (SQLite to PostgreSQL or back), then check both sides' content checksums.
    #[command(
        after_help = "Example: goniod db copy --from data/goniod.db --to postgres://goniod@db.lab/goniod"
    )]
    Copy(CopyArgs),
    /// Row counts and content checksums (SHA-256) of every table.
    #[command(after_help = "Example: goniod db checksum --database data/goniod.db")]
    Checksum(ChecksumArgs),
}

#[derive(clap::Args, Debug)]
pub struct CopyArgs {
    /// The source: an SQLite file or `postgres://...`.
    #[arg(long)]
    pub from: String,
    /// The target, which must hold no data yet (created and migrated if new).
    #[arg(long)]
    pub to: String,
    /// Print the checksums as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct ChecksumArgs {
    #[arg(long)]
    pub database: String,
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: DbCommand) -> Result<()> {
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async {
        match c {
            DbCommand::Copy(a) => copy_cmd(a).await,
            DbCommand::Checksum(a) => checksum_cmd(a).await,
        }
    })
}

async fn open(text: &str, flag: &str) -> Result<Store> {
    let locator = Locator::parse(text);
    if let Locator::Sqlite(p) = &locator {
        if flag == "--from" && !p.exists() {
            anyhow::bail!("{flag} {}: no such database file", p.display());
        }
    }
    Store::connect(&locator, 4)
        .await
        .with_context(|| format!("{flag} {}", locator.display()))
}

async fn copy_cmd(a: CopyArgs) -> Result<()> {
    if Locator::parse(&a.from) == Locator::parse(&a.to) {
        anyhow::bail!("--from and --to name the same database");
    }
    let from = open(&a.from, "--from").await?;
    let to = open(&a.to, "--to").await?;
    let mut bar = super::progress::Progress::spinner("db copy", "copying every table");
    let report = copy::copy(&from, &to, &|table, rows| {
        tracing::debug!(table, rows, "copied");
    })
    .await;
    bar.finish();
    let report = report?;
    print_sums(&report.tables, a.json)?;
    if !a.json {
        println!(
            "copied {} -> {}: every table's rows and checksum match",
            from.locator().display(),
            to.locator().display()
        );
    }
    from.close().await;
    to.close().await;
    Ok(())
}

async fn checksum_cmd(a: ChecksumArgs) -> Result<()> {
    let store = open(&a.database, "--database").await?;
    let sums = store.checksums().await?;
    print_sums(&sums, a.json)?;
    store.close().await;
    Ok(())
}

fn print_sums(sums: &[goniod::store::schema::TableSum], json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(sums)?);
        return Ok(());
    }
    for s in sums {
        println!("{:<14} {:>10} rows  sha256 {}", s.table, s.rows, s.sha256);
    }
    Ok(())
}
