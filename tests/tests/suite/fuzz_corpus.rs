//! Every input of the fuzz corpus (`fuzz/corpus/<target>`: the seeds and
//! what fuzzing found) through the same code its fuzz target runs
//! (`fuzz/inputs/<target>.rs`): none may panic. CI's regression check of
//! the readers of untrusted input, deterministic and in the suite's build;
//! fuzzing for new inputs is `scripts/fuzz`, by hand (fuzz/README.md).

use std::path::Path;

#[path = "../../../fuzz/inputs/calibration_json.rs"]
mod calibration_json;
#[path = "../../../fuzz/inputs/feed_csv.rs"]
mod feed_csv;
#[path = "../../../fuzz/inputs/igtl_decoder.rs"]
mod igtl_decoder;
#[path = "../../../fuzz/inputs/plus_sequence.rs"]
mod plus_sequence;
#[path = "../../../fuzz/inputs/robot_toml.rs"]
mod robot_toml;
#[path = "../../../fuzz/inputs/ros_control.rs"]
mod ros_control;
#[path = "../../../fuzz/inputs/targets_file.rs"]
mod targets_file;

/// A fuzz target's code: one input in, nothing out but a panic if wrong.
type Reads = fn(&[u8]);

const TARGETS: [(&str, Reads); 7] = [
    ("calibration_json", calibration_json::one),
    ("feed_csv", feed_csv::one),
    ("igtl_decoder", igtl_decoder::one),
    ("plus_sequence", plus_sequence::one),
    ("robot_toml", robot_toml::one),
    ("ros_control", ros_control::one),
    ("targets_file", targets_file::one),
];

#[test]
fn every_input_of_the_fuzz_corpus_is_read_without_a_panic() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
    for (target, one) in TARGETS {
        let dir = corpus.join(target);
        let mut inputs = 0;
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let file = entry.unwrap().path();
            let data = std::fs::read(&file).unwrap();
            let read = std::panic::catch_unwind(|| one(&data));
            assert!(read.is_ok(), "{target}: {} panicked", file.display());
            inputs += 1;
        }
        assert!(inputs > 0, "{target}: an empty corpus");
        eprintln!("{target}: {inputs} inputs read");
    }
}
