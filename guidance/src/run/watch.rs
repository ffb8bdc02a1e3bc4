//! The watch while the run lasts: the joint states and setpoints the
//! launcher witnesses, the children it restarts, the status line.

use super::*;

/// How often the launcher reads its witnesses: every 5 ms, or sooner where
/// the fastest stream (the tracking rate, or the encoders at their most)
/// would fill a quarter of a witness's
/// [`transport::services::SUBSCRIBER_BUFFER`] in less.
pub(super) fn witness_period(tracking_rate_hz: f64) -> Duration {
    let fastest_hz = tracking_rate_hz.max(robot_model::MAX_ENCODER_RATE_HZ);
    let quarter = transport::services::SUBSCRIBER_BUFFER as f64 / 4.0;
    Duration::from_secs_f64((quarter / fastest_hz).clamp(1e-4, 5e-3))
}

/// The launcher's witnesses of the streams: they outlive a killed process.
/// None of them wakes the launcher: it reads them every [`witness_period`].
/// Woken by every setpoint, it cost the controller a cross-CPU wake-up on
/// each send, ahead of the plant's (docs/decisions/0131-the-pipeline-s-cpu-kept-awake.md).
pub(super) struct Witnesses {
    pub(super) setpoints: IoxSource<JointSetpoint>,
    pub(super) markers: IoxSource<MarkerSample>,
    pub(super) poses: IoxSource<PoseEstimate>,
    pub(super) target_events: IoxSource<TargetEvent>,
    pub(super) joint_states: IoxSource<JointState>,
    /// Reused for each batch of poses, so the account allocates nothing.
    pub(super) pose_batch: Vec<(u64, u64, Option<shared_types::wire::PoseStatus>)>,
    pub(super) marker_batch: Vec<u64>,
}

impl Witnesses {
    pub(super) fn open(node: &Rc<Node<Events>>, services: &Services) -> Result<Self> {
        let link = IoxLink::on(node.clone(), WaitMode::Block);
        let setpoints = link.polled(&services.setpoints())?;
        let markers = link.polled(&services.markers())?;
        let poses = link.polled(&services.poses())?;
        let target_events = link.polled(&services.target_events())?;
        let joint_states = link.polled(&services.joint_states())?;
        Ok(Self {
            setpoints,
            markers,
            poses,
            target_events,
            joint_states,
            pose_batch: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
            marker_batch: Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER),
        })
    }

    /// Hands what the witnesses of markers, poses and joint states hold to
    /// the account: poses first, then markers, so every pose's sample is in
    /// hand.
    pub(super) fn drain_into(&mut self, audit: &mut Audit) -> Result<()> {
        self.pose_batch.clear();
        while let Some(p) = self.poses.try_receive()? {
            self.pose_batch
                .push((p.acquired_ns, p.registered_ns, p.status()));
        }
        self.marker_batch.clear();
        while let Some(m) = self.markers.try_receive()? {
            self.marker_batch.push(m.acquired_ns);
        }
        audit.batch(&self.pose_batch, &self.marker_batch);
        while let Some(j) = self.joint_states.try_receive()? {
            audit.joint_state(j.seq, self.joint_states.take_new_publishers() > 0);
        }
        Ok(())
    }
}

/// What the watch saw.
pub(super) struct Watched {
    pub(super) died: Option<(Process, std::process::ExitStatus)>,
    pub(super) interrupted: bool,
    pub(super) duration_s: f64,
    pub(super) target_events: Vec<TargetEvent>,
    pub(super) memory: BTreeMap<Process, Memory>,
}

/// Watches the run until the controller is done, the duration passes, a
/// child dies past its restarts, or Ctrl-C: a live status line, the
/// launcher's account, restarts and memory readings.
pub(super) fn watch(
    (args, flags): (&RunArgs, &ChildFlags),
    node: &Node<Events>,
    children: &mut Supervisor,
    witnesses: &mut Witnesses,
    audit: &mut Audit,
) -> Result<Watched> {
    let mut watch = Watch::new(args);
    let period = witness_period(args.scanner.rate);
    loop {
        std::thread::sleep(period);
        if stop_requested() || terminating(node) {
            watch.watched.interrupted = true;
            break;
        }
        watch.take_streams(witnesses, audit)?;
        watch.draw();
        if watch.on_death(args, children, audit) {
            break;
        }
        watch.restart_the_due((args, flags), node, children, audit)?;
        watch.read_memory(args, children);
        if watch.start.elapsed().as_secs_f64() >= args.duration_s() {
            break;
        }
    }
    watch.bar.finish_and_clear();
    watch.watched.duration_s = watch.start.elapsed().as_secs_f64();
    Ok(watch.watched)
}

/// The watch's state between its rounds.
pub(super) struct Watch {
    pub(super) bar: indicatif::ProgressBar,
    pub(super) start: Instant,
    /// The control path as the launcher's witness sees it, for the status line.
    pub(super) control_path: Latency,
    pub(super) last: Option<JointSetpoint>,
    pub(super) last_draw: Instant,
    pub(super) watched: Watched,
    /// The audit's entry of each death not yet restarted, by process.
    pub(super) open_deaths: BTreeMap<Process, usize>,
    pub(super) last_memory_reading: Instant,
    pub(super) restart_delay: Duration,
}

impl Watch {
    pub(super) fn new(args: &RunArgs) -> Self {
        Self {
            bar: if args.quiet {
                indicatif::ProgressBar::hidden()
            } else {
                indicatif::ProgressBar::new_spinner()
            },
            start: Instant::now(),
            control_path: Latency::default(),
            last: None,
            last_draw: Instant::now(),
            watched: Watched {
                died: None,
                interrupted: false,
                duration_s: 0.0,
                target_events: Vec::new(),
                memory: BTreeMap::new(),
            },
            open_deaths: BTreeMap::new(),
            last_memory_reading: Instant::now(),
            restart_delay: Duration::from_secs_f64(args.restart_delay_ms / 1e3),
        }
    }

    /// The witnesses' streams into the audit, the setpoints into the status
    /// line, the target events kept.
    pub(super) fn take_streams(
        &mut self,
        witnesses: &mut Witnesses,
        audit: &mut Audit,
    ) -> Result<()> {
        witnesses.drain_into(audit)?;
        while let Some(sp) = witnesses.setpoints.try_receive()? {
            if sp.acquired_ns != 0 {
                self.control_path
                    .record_between(sp.acquired_ns, sp.commanded_ns);
            }
            audit.setpoint(sp.commanded_ns, sp.acquired_ns, sp.status());
            self.last = Some(sp);
        }
        while let Some(e) = witnesses.target_events.try_receive()? {
            self.watched.target_events.push(e);
        }
        Ok(())
    }

    /// The live status line, ten times a second.
    pub(super) fn draw(&mut self) {
        if self.last_draw.elapsed() > Duration::from_millis(100) {
            self.last_draw = Instant::now();
            self.bar.set_message(status_line(
                self.start,
                self.last.as_ref(),
                &self.control_path,
            ));
            self.bar.tick();
        }
    }

    /// A child that ended: the controller done ends the run, one past its
    /// restarts ends it as died; any other is marked down for a restart.
    /// Whether the run ends.
    pub(super) fn on_death(
        &mut self,
        args: &RunArgs,
        children: &mut Supervisor,
        audit: &mut Audit,
    ) -> bool {
        let Some(c) = children.newly_ended() else {
            return false;
        };
        let status = c.poll().expect("ended");
        if c.name == Process::Controller && status.success() {
            return true;
        }
        if c.restarts >= args.restart_limit {
            self.watched.died = Some((c.name, status));
            return true;
        }
        let at_s = self.start.elapsed().as_secs_f64();
        c.down = Some(Down { at_s, status });
        let name = c.name;
        self.open_deaths.insert(
            name,
            audit.died(Restart::death(
                name,
                describe(&status),
                at_s,
                shared_types::clock::monotonic_ns(),
            )),
        );
        self.bar.suspend(|| {
            eprintln!(
                "guidance: {name} died ({}) at {at_s:.2} s; restarting in {} ms",
                describe(&status),
                args.restart_delay_ms
            )
        });
        false
    }

    /// Restarts a child whose restart delay has passed, once what the dead
    /// process left in shared memory is cleared; a controller resumes at
    /// the first target it had not finished.
    pub(super) fn restart_the_due(
        &mut self,
        (args, flags): (&RunArgs, &ChildFlags),
        node: &Node<Events>,
        children: &mut Supervisor,
        audit: &mut Audit,
    ) -> Result<()> {
        let Some(name) =
            children.due_for_restart(self.start.elapsed().as_secs_f64(), self.restart_delay)
        else {
            return Ok(());
        };
        let cleaned = node.try_cleanup_dead_nodes();
        // A restarted controller resumes after the targets already done.
        let line = match name {
            Process::Controller => Some(flags.controller_line(self.watched.target_events.len())?),
            _ => None,
        };
        let restarts = children.restart(name, line)?;
        if let Some(m) = self.watched.memory.get_mut(&name) {
            m.restarted();
        }
        if let Some(i) = self.open_deaths.remove(&name) {
            audit.restarted(i, self.start.elapsed().as_secs_f64(), cleaned.cleanups);
        }
        self.bar.suspend(|| {
            eprintln!(
                "guidance: {name} restarted ({restarts} of {}); {} dead node(s) cleaned up",
                args.restart_limit, cleaned.cleanups
            )
        });
        Ok(())
    }

    /// Each running process's resident memory, once a second.
    pub(super) fn read_memory(&mut self, args: &RunArgs, children: &Supervisor) {
        if self.last_memory_reading.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_memory_reading = Instant::now();
        let t = self.start.elapsed().as_secs_f64();
        let running = children
            .children()
            .iter()
            .filter(|c| c.down.is_none())
            .map(|c| (c.name, c.pid()));
        for (name, pid) in running.chain([(Process::Guidance, std::process::id())]) {
            if let Some(kib) = guidance::audit::rss_kib(pid) {
                self.watched
                    .memory
                    .entry(name)
                    .or_default()
                    .read(t, kib, args.warmup_s);
            }
        }
    }
}

pub(super) fn status_line(
    start: Instant,
    last: Option<&JointSetpoint>,
    control_path: &Latency,
) -> String {
    let t = start.elapsed().as_secs_f64();
    match last {
        Some(sp) => format!(
            "{t:5.1} s | sample {} | target {} {} | tracked error {:.3} mm | p99 acquired→setpoint {:.1} µs",
            sp.source_seq,
            sp.target_id,
            sp.status().map_or("?", SetpointStatus::name),
            sp.predicted_tip_error_mm,
            control_path.quantile(0.99) as f64 / 1000.0
        ),
        None => format!("{t:5.1} s | waiting for the first setpoint"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_witnesses_are_read_before_a_quarter_of_their_buffer_fills() {
        // At MRI rates and the encoders' fastest, every 5 ms.
        assert_eq!(witness_period(500.0), Duration::from_millis(5));
        // At 100 kHz tracking, 64 samples come in 0.64 ms.
        assert_eq!(witness_period(100_000.0), Duration::from_micros(640));
        for rate in [1.0_f64, 1_000.0, 20_000.0, 100_000.0] {
            let fastest = rate.max(robot_model::MAX_ENCODER_RATE_HZ);
            let arriving = witness_period(rate).as_secs_f64() * fastest;
            assert!(
                arriving <= transport::services::SUBSCRIBER_BUFFER as f64 / 4.0 + 1e-9,
                "{rate} Hz: {arriving} samples between reads"
            );
        }
    }
}
