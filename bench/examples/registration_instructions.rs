//! Registration's work on `ITERATIONS` marker samples of a robot with
//! `MARKERS` markers, for an instruction count that load cannot move:
//!
//! ```sh
//! cargo build --release -p bench --example registration_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/registration_instructions 16 10000
//! ```
//!
//! The count of a run of N samples less that of a run of 0, over N, is
//! the instructions per sample (`scripts/control-path-sweep` quotes it).

use std::hint::black_box;

use anyhow::{Context, Result, bail};
use bench::Setup;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [markers, iterations] = args.as_slice() else {
        bail!("usage: registration_instructions MARKERS ITERATIONS");
    };
    let markers: usize = markers
        .parse()
        .with_context(|| format!("MARKERS `{markers}`: not a count"))?;
    let iterations: usize = iterations
        .parse()
        .with_context(|| format!("ITERATIONS `{iterations}`: not a count"))?;
    let setup = Setup::new(markers).with_context(|| format!("a robot with {markers} markers"))?;
    let estimator = setup.estimator();
    let mut fitted = 0usize;
    for (i, sample) in setup.samples.iter().cycle().take(iterations).enumerate() {
        let pose = estimator.estimate_sample(black_box(sample), i as u64);
        fitted += usize::from(pose.status().is_some());
    }
    println!("{iterations} samples of {markers} markers, {fitted} with a status");
    Ok(())
}
