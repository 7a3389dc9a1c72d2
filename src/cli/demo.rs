//! `drlisa demo`: the built-in demo data, generated on first use and cached.

use super::Bar;
use anyhow::Result;

pub fn run() -> Result<()> {
    let dir = drlisa::sim::demo::demo_dir();
    let cached = dir.join("COMPLETE").exists();
    let bar = Bar::new();
    let start = std::time::Instant::now();
    let out = drlisa::sim::demo::ensure(&bar)?;
    bar.finish();
    if cached {
        println!("demo data (cached): {}", dir.display());
    } else {
        println!("generated the demo data in {:.1} s: {}", start.elapsed().as_secs_f64(), dir.display());
    }
    println!("size on disk: {:.1} MB\n", dir_size(&dir) as f64 / 1e6);
    for seq in std::iter::once(&out.teach).chain(&out.repeats) {
        println!("{}\n", drlisa::Sequence::open(seq)?.summary()?);
    }
    Ok(())
}

fn dir_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| {
            let p = e.path();
            if p.is_dir() { dir_size(&p) } else { e.metadata().map(|m| m.len()).unwrap_or(0) }
        })
        .sum()
}
