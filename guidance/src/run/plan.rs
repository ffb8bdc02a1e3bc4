//! What a run is set to before its processes start: the calibration and
//! the transmissions it takes, its set-up for the report, the waits and the
//! placement.

use super::*;

/// The run's calibration: the user's, or the simulated robot's, made now.
pub(super) fn calibration_for(
    args: &RunArgs,
    binaries: &Binaries,
    dir: &Path,
    config: &SimulatedConfig,
) -> Result<Calibrated> {
    Ok(match &args.calibration {
        Some(file) => Calibrated {
            calibration: file.clone(),
            sweeps: Vec::new(),
            errors_vs_truth: None,
        },
        None => {
            let c = calibrate_simulated_robot(binaries, dir, config).inspect_err(|_| {
                eprintln!("guidance: logs and recordings in {}", dir.display());
            })?;
            eprintln!("guidance: {}", c.summary());
            c
        }
    })
}

/// The transmissions for a run: the user's file; none for `--no-transmissions`
/// or a servo other than the fused one; a real robot's from its calibration
/// (`timing_calibrated`: it holds them); else those the tracker's timing
/// measured, or a temporal calibration of their own.
pub(super) fn transmissions_for(
    args: &RunArgs,
    binaries: &Binaries,
    dir: &Path,
    calibrated: &Calibrated,
    (timed, timing_calibrated): (Option<&TimedTracker>, bool),
) -> Result<Transmissions> {
    let none = |source| Transmissions {
        file: None,
        source,
        calibration: None,
    };
    if let Some(file) = &args.transmissions {
        // Read by `check_flags` already: a bad file stops the run before
        // any process starts.
        return Ok(Transmissions {
            file: Some(file.clone()),
            source: TransmissionsSource::Given,
            calibration: None,
        });
    }
    if args.no_transmissions {
        return Ok(none(TransmissionsSource::Off));
    }
    if args.servo_mode() != ServoMode::Fused {
        return Ok(none(TransmissionsSource::Unused));
    }
    // A real robot's are measured by `guidance calibrate`'s steps, into
    // its calibration.
    if !args.backend().records_in_simulated_time() {
        return Ok(match (&args.calibration, timing_calibrated) {
            (Some(file), true) => Transmissions {
                file: Some(file.clone()),
                source: TransmissionsSource::Calibrated,
                calibration: None,
            },
            _ => none(TransmissionsSource::NotMeasured),
        });
    }
    if let Some(t) = timed {
        for line in t.transmissions_summary() {
            eprintln!("guidance: {line}");
        }
        return Ok(Transmissions {
            file: Some(t.file.clone()),
            source: TransmissionsSource::Measured,
            calibration: None,
        });
    }
    let measured = time_simulated_tracker(
        binaries,
        &dir.join("transmissions"),
        args.config.as_deref(),
        &calibrated.calibration,
        &transmission_recording(),
    )?;
    for line in measured.transmissions_summary() {
        eprintln!("guidance: {line}");
    }
    Ok(Transmissions {
        file: Some(measured.file.clone()),
        source: TransmissionsSource::Measured,
        calibration: Some(measured),
    })
}

/// How the run is set up, for its report.
pub(super) fn run_setup(
    args: &RunArgs,
    (services, dir): (&Services, &Path),
    calibrated: &Calibrated,
    (tracking_delay_ms, timed): (f64, Option<&TimedTracker>),
    transmissions: &Transmissions,
) -> RunSetup {
    RunSetup {
        prefix: services.prefix().to_string(),
        run_dir: dir.display().to_string(),
        rate_hz: args.scanner.rate,
        tracking_latency_ms: args.scanner.tracking_latency_ms,
        tracking_jitter_ms: args.scanner.tracking_jitter_ms,
        stamps: args.scanner.stamps.name().to_string(),
        tracking_delay_ms,
        temporal_calibration: timed.cloned(),
        transmissions: transmissions.clone(),
        open_loop: args.open_loop,
        servo: args.servo_mode().name().to_string(),
        wait: args.wait.name().to_string(),
        waits: waits_of(args.wait, args.placement),
        placement: args.placement.name().to_string(),
        pipeline_idle: args.pipeline_idle.name().to_string(),
        igtl_control: args.igtl_control,
        igtl_viewer_port: args.igtl_control.then_some(args.igtl_viewer_port),
        faults: args.faults.iter().map(ToString::to_string).collect(),
        brp_dialect: args
            .igtl_control
            .then(|| args.brp_dialect.name().to_string()),
        ros2: Ros2Run {
            graph: args.ros2,
            control: args.ros2_control,
            bag: args.bag.clone(),
        },
        warmup_s: args.warmup_s,
        calibration_errors_vs_truth: calibrated.errors_vs_truth,
    }
}

/// How each process of the pipeline waits, for the report.
pub(super) fn waits_of(choice: WaitChoice, placement: Placement) -> BTreeMap<String, String> {
    let cores = guidance::supervisor::available_cores();
    PIPELINE
        .into_iter()
        .map(|p| {
            (
                p.to_string(),
                placement.wait_of(p, cores, choice).name().to_string(),
            )
        })
        .collect()
}

/// The pollers that keep the pipeline's CPUs awake, as `--pipeline-idle`
/// says (none for `halt`, or a placement that pins nothing).
pub(super) fn keep_pipeline_awake(args: &RunArgs, cores: usize) -> Result<Option<KeepAwake>> {
    Ok(match args.pipeline_idle {
        PipelineIdle::Poll => Some(KeepAwake::start(&args.placement.pipeline_cpus(cores))?),
        PipelineIdle::Halt => None,
    })
}

/// Places the launcher itself as `placement` says of it.
pub(super) fn place_launcher(
    placement: Placement,
    cores: usize,
) -> Result<transport::placement::Applied> {
    Ok(transport::placement::apply(placement.of(
        "guidance",
        cores,
        WaitMode::Block,
    ))?)
}
