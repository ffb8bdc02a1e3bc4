//! The integration tests, one binary of modules: every module runs the real
//! binaries (or the geometry core end to end) on real files, real shared
//! memory and real sockets.
//!
//! One binary, not one per file: each test binary links the whole workspace,
//! and in one binary the harness runs tests of different modules side by
//! side, as it always ran the tests of one file. Every test isolates itself
//! (its own prefix, port and directory), so none depends on running alone.
//! Run one module with `cargo test -p integration-tests --test suite
//! navigation::`.

mod acceptance;
// Next by name, the order the harness starts tests in: its calibration
// test is the suite's longest (about 200 s), and started near the end it
// ran alone for a hundred seconds after the rest.
mod acceptance_ros2_control;
mod bad_files_and_permissions;
mod bench;
mod calibration_accuracy;
mod calibration_refusals;
mod cli_calibration;
mod cli_kinematics;
mod closed_loop_core;
mod crash_restart;
mod drive_host;
mod flood;
mod fuzz_corpus;
mod guidance_run;
mod igtl_tls;
mod input_gates;
mod late_drives;
mod layout;
mod mri_rates;
mod navigation;
mod network_exposure;
mod openigtlink;
mod pipeline_processes;
mod readme;
mod ros2;
mod stops;
mod wait_modes;
