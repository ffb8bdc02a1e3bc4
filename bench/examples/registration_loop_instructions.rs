//! The shipped registration loop (`registration::service::run`, its
//! draining, sequence, freshest and accounting with the registration
//! itself) on `ITERATIONS` wake-ups of `BATCH` marker samples each, over
//! an in-memory source, for an instruction count that load cannot move:
//!
//! ```sh
//! cargo build --release -p bench --example registration_loop_instructions
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/registration_loop_instructions 2 10000
//! ```
//!
//! The count of a run of N wake-ups less that of a run of 0, over N, is
//! the loop's instructions per wake-up: what a change to how the loop
//! takes its input costs, beside `registration_instructions` (the
//! registration alone).

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use bench::Setup;
use shared_types::wire::{MarkerSample, PoseEstimate};
use transport::link::{LinkError, Sink, Source, Wait, Waker};

/// The wake-ups still to come, and the batch of the one rung.
#[derive(Default)]
struct Batches {
    to_come: VecDeque<Vec<MarkerSample>>,
    rung: VecDeque<MarkerSample>,
}

/// The loop's source: the batch rung.
struct Markers(Rc<RefCell<Batches>>);

impl Source<MarkerSample> for Markers {
    fn try_receive(&mut self) -> Result<Option<MarkerSample>, LinkError> {
        Ok(self.0.borrow_mut().rung.pop_front())
    }
}

/// Rings once per batch, then says the feed has gone.
struct Ring(Rc<RefCell<Batches>>);

impl Waker for Ring {
    fn wait(&mut self, _timeout: Duration) -> Result<Wait, LinkError> {
        let mut b = self.0.borrow_mut();
        match b.to_come.pop_front() {
            Some(batch) => {
                b.rung = batch.into();
                Ok(Wait::Ready)
            }
            None => Ok(Wait::Gone),
        }
    }
}

/// Counts the poses and drops them.
struct Counted(usize);

impl Sink<PoseEstimate> for Counted {
    fn send(&mut self, value: PoseEstimate) -> Result<usize, LinkError> {
        std::hint::black_box(value);
        self.0 += 1;
        Ok(1)
    }

    fn subscribers(&mut self) -> usize {
        1
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [batch, iterations] = args.as_slice() else {
        bail!("usage: registration_loop_instructions BATCH ITERATIONS");
    };
    let batch: usize = batch
        .parse()
        .with_context(|| format!("BATCH `{batch}`: not a count"))?;
    let iterations: usize = iterations
        .parse()
        .with_context(|| format!("ITERATIONS `{iterations}`: not a count"))?;
    let setup = Setup::new(4).context("a robot with 4 markers")?;
    let mut seq = 0u64;
    let mut samples = setup.samples.iter().cycle();
    let to_come = (0..iterations)
        .map(|_| {
            (0..batch)
                .filter_map(|_| samples.next())
                .map(|s| {
                    seq += 1;
                    MarkerSample { seq, ..*s }
                })
                .collect()
        })
        .collect();
    let batches = Rc::new(RefCell::new(Batches {
        to_come,
        rung: VecDeque::new(),
    }));
    let mut poses = Counted(0);
    let stats = bench::roles::registration(
        &mut Markers(batches.clone()),
        &mut poses,
        &mut Ring(batches),
        &setup,
    )?;
    let counts = stats.consumed.unwrap_or_default();
    println!(
        "{iterations} wake-ups of {batch}: {} poses, {} processed, {} superseded",
        poses.0, counts.processed, counts.superseded
    );
    Ok(())
}
