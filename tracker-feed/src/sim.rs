//! `tracker-feed sim`: the simulated robot and scanner, closed through the
//! setpoints. One thread runs the plant's clock: the encoders at their rate,
//! the scanner's acquisitions at the tracking rate, and each sample's
//! delivery its latency later (the pure schedule is [`TrackerTiming`]);
//! another applies setpoints the moment they arrive.

use shared_types::process::Process;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use drive_host::stops::{Present, StopWatch, in_degrees};
use formats::feed::FeedSample;
use rand::SeedableRng;
use rand::rngs::StdRng;
use robot_model::{ExitAngle, Joints, MAX_ENCODER_RATE_HZ};
use shared_types::clock::{monotonic_ns, thread_cpu_ns};
use shared_types::figures::{FeedFigures, FinalJoints, HoldMotion, PlantFigures, TrackingFigures};
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{Latency, hop};
use shared_types::wire::{JointSetpoint, JointState, MarkerSample, SetpointStatus};
use simulator::SimulatedConfig;
use simulator::faults::Struck;
use simulator::plant::Simulation;
use simulator::score::Scorecard;
use simulator::synthetic::SyntheticRobot;
use simulator::timing::{Stamps, TrackerSchedule, TrackerTiming};
use tracker_feed::service::pace_until;
use transport::link::{Wait, Waker};
use transport::sequenced::drain_by_publisher;
use transport::services::{IoxLink, Outbox, ProcessArgs, WaitMode, stop_requested};

use crate::live::wait_for_subscribers;
use tracker_feed::args::SimArgs;

/// `tracker-feed sim`'s command line: its own flags (typed in the
/// library, for the launcher) and the flags every process shares.
#[derive(clap::Args)]
pub struct SimCommand {
    #[command(flatten)]
    sim: SimArgs,
    #[command(flatten)]
    process: ProcessArgs,
}

/// What the two threads share: the plant, brought up to the time of each
/// thing that happens to it, and what the setpoints say.
struct Shared {
    sim: Simulation,
    /// The plant's time (ns).
    now_ns: u64,
    /// The target of the latest setpoint.
    target: Option<(u32, nalgebra::Point3<f64>)>,
    /// Whether the latest setpoint holds.
    holding: bool,
    /// When the plant started (ns).
    start_ns: u64,
    /// What each hold did to the plant.
    stops: StopWatch,
    /// The motors' truth at the last ticks (ns, mm/rad/mm), for their speed.
    motor_trail: std::collections::VecDeque<(u64, [f64; 3])>,
    /// What the drive host does to the drives, for their readings.
    marks: drive_host::ReadingMarks,
}

/// The span the motors' present speed is taken over, in the stop records
/// (ns): a motor that follows a staircase of setpoints (one a ms) speeds up
/// at each and slows between them, so its speed at one instant, or over one
/// step seen at a random moment, swings by a tenth (tried: STOPs then
/// judged by 1 ms failed by up to 2 mm at 190 mm/s). Over five steps it is
/// their mean, which lags a motor that is speeding up by 2.5 ms.
const PRESENT_SPEED_NS: u64 = 5_000_000;

impl Shared {
    /// Steps the plant to `t_ns`.
    fn advance_to(&mut self, t_ns: u64) {
        if t_ns > self.now_ns {
            self.sim.advance((t_ns - self.now_ns) as f64 / 1e9);
            self.now_ns = t_ns;
        }
    }

    /// The truth the stop records are kept in: motors and joints (mm, °, mm)
    /// and the motors' mean speed over the last [`PRESENT_SPEED_NS`] (mm/s,
    /// °/s, mm/s).
    fn truth(&self) -> ([f64; 3], [f64; 3], [f64; 3]) {
        truth_of(&self.sim, &self.motor_trail, self.now_ns)
    }

    /// Keeps the motors' truth of this tick for the present speed.
    fn trail_motors(&mut self) {
        let now = self.now_ns;
        self.motor_trail
            .push_back((now, self.sim.drives().motors()));
        while self
            .motor_trail
            .front()
            .is_some_and(|(t, _)| now.saturating_sub(*t) > 2 * PRESENT_SPEED_NS)
        {
            self.motor_trail.pop_front();
        }
    }

    /// A setpoint of `status` reached the plant: a hold begins a stop
    /// record (from the truth then), a motion ends it.
    fn record_stop(&mut self, status: Option<SetpointStatus>) {
        let at_s = self.now_ns.saturating_sub(self.start_ns) as f64 / 1e9;
        let Self {
            sim,
            motor_trail,
            now_ns,
            stops,
            ..
        } = self;
        stops.acted(status, at_s, || {
            let (motors, speed, joints) = truth_of(sim, motor_trail, *now_ns);
            Present::seen(motors, speed, Some(joints))
        });
    }
}

/// The plant's truth at `now_ns` (see [`Shared::truth`]), the motors' speed
/// from their `trail`.
fn truth_of(
    sim: &Simulation,
    trail: &std::collections::VecDeque<(u64, [f64; 3])>,
    now_ns: u64,
) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let d = sim.drives();
    let a = d.actual();
    let motors = d.motors();
    let since = now_ns.saturating_sub(PRESENT_SPEED_NS);
    let speed = match trail.iter().find(|(t, _)| *t >= since) {
        Some((t, then)) if *t < now_ns => {
            let dt_s = (now_ns - t) as f64 / 1e9;
            std::array::from_fn(|j| (motors[j] - then[j]) / dt_s)
        }
        _ => d.motor_speed(),
    };
    (
        in_degrees(motors),
        in_degrees(speed),
        in_degrees(a.to_array()),
    )
}

fn lock(shared: &Mutex<Shared>) -> Result<std::sync::MutexGuard<'_, Shared>> {
    shared
        .lock()
        .map_err(|_| anyhow::anyhow!("plant state poisoned"))
}

/// The simulated drives as the drive host drives them: each call brings
/// the plant up to its time first. Off and held, a drive stops where its
/// motor truly is (a real drive's own loop knows that; the setpoints carry
/// only the controller's newest reading, which a late one has passed).
struct PlantDrive<'a> {
    shared: &'a Mutex<Shared>,
}

/// The plant's state was poisoned by a panic on the clock thread.
#[derive(Debug, thiserror::Error)]
#[error("plant state poisoned")]
struct PlantPoisoned;

impl PlantDrive<'_> {
    fn at(&self, now_ns: u64) -> Result<std::sync::MutexGuard<'_, Shared>, PlantPoisoned> {
        let mut s = self.shared.lock().map_err(|_| PlantPoisoned)?;
        s.advance_to(now_ns);
        Ok(s)
    }

    fn command(&self, to: [f64; 3], now_ns: u64) -> Result<(), PlantPoisoned> {
        self.at(now_ns)?.sim.command(&Joints::from(to));
        Ok(())
    }
}

impl drive_host::Drive for PlantDrive<'_> {
    type Error = PlantPoisoned;

    fn hold(&mut self, now_ns: u64) -> Result<(), PlantPoisoned> {
        let motors = self.at(now_ns)?.sim.drives().motors();
        self.command(motors, now_ns)
    }

    fn write(&mut self, joints: [f64; 3], now_ns: u64) -> Result<(), PlantPoisoned> {
        self.command(joints, now_ns)
    }
}

/// What the setpoint thread measured.
#[derive(Default)]
struct SetpointSide {
    to_plant: Latency,
    whole_loop: Latency,
    host: drive_host::HostCounts,
    cpu_ns: u64,
}

/// Receives setpoints until `stop`, woken by the service's event so each is
/// applied the moment it arrives (not at the next tick), through the drive
/// host; then keeps the plant's records of it (the target, the holds).
fn receive_setpoints(
    services: &transport::services::Services,
    wait: WaitMode,
    host: drive_host::HostConfig,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
    listening: std::sync::mpsc::Sender<()>,
) -> Result<SetpointSide> {
    let mut link = IoxLink::new(services, "tracker-feed-plant", wait)?;
    let mut setpoints = link.source::<JointSetpoint>(&services.setpoints())?;
    let (_node, mut wake) = link.into_waker();
    // The drives report only once they take setpoints: a controller that
    // commands on their first readings is heard.
    let _ = listening.send(());
    let mut side = SetpointSide::default();
    let mut host = drive_host::DriveHost::new(PlantDrive { shared }, host);
    // What one wake-up drains, taken by the host together (as a driver's
    // thread takes what came since its last cycle): a STOP that waited
    // with motion it overtook drops that motion. Kept, so no wake-up
    // allocates once it has held the most.
    let mut drained: Vec<JointSetpoint> = Vec::new();
    let cpu_start = thread_cpu_ns();
    while !stop.load(Ordering::Relaxed) {
        if wake.wait(Duration::from_millis(20))? == Wait::Stop {
            break;
        }
        // The old commander's setpoints are taken as their own batch.
        drain_by_publisher(&mut setpoints, &mut drained, |batch, new_commander| {
            if new_commander {
                eprintln!(
                    "tracker-feed: setpoints from a new publisher (controller restarted): its sequence starts again"
                );
                host.new_commander();
            }
            let received = monotonic_ns();
            for sp in batch {
                wake.observed(0, sp.commanded_ns);
                side.to_plant.record_between(sp.commanded_ns, received);
                if sp.acquired_ns != 0 {
                    side.whole_loop.record_between(sp.acquired_ns, received);
                }
            }
            take_drained(&mut host, batch, shared)
        })?;
        if host.watch(monotonic_ns())? {
            lock(shared)?.marks = host.marks();
        }
    }
    side.host = host.counts().clone();
    side.cpu_ns = thread_cpu_ns() - cpu_start;
    Ok(side)
}

/// Gives the host what was drained together, and keeps the plant's records
/// of the setpoint the drives acted on: its stop record, the target it
/// names, and whether it holds. The readings are marked with what the host
/// now does to the drives.
fn take_drained(
    host: &mut drive_host::DriveHost<PlantDrive<'_>>,
    drained: &[JointSetpoint],
    shared: &Mutex<Shared>,
) -> Result<()> {
    let acted = host.take(drained, monotonic_ns())?;
    let marks = host.marks();
    let mut s = lock(shared)?;
    s.marks = marks;
    let Some(acted) = acted else {
        return Ok(());
    };
    let status = acted.status();
    s.record_stop(status);
    s.target = Some((
        acted.target_id,
        nalgebra::Point3::from(acted.target_scanner_mm),
    ));
    s.holding = matches!(
        status,
        Some(
            SetpointStatus::Holding
                | SetpointStatus::DrivesOff
                | SetpointStatus::DrivesOn
                | SetpointStatus::Faulted
        )
    );
    Ok(())
}

/// How far the encoders moved while the controller held (mm, °, mm): a
/// hold that holds moves nothing.
#[derive(Debug, Default)]
struct HoldWatch {
    at_hold: Option<[f64; 3]>,
    motion: HoldMotion,
}

impl HoldWatch {
    fn see(&mut self, holding: bool, e: &Joints) {
        let e = [
            e.translation_mm,
            e.rotation_rad.to_degrees(),
            e.insertion_mm,
        ];
        match (holding, self.at_hold) {
            (true, None) => {
                self.at_hold = Some(e);
                self.motion.spells += 1;
            }
            (true, Some(h)) => {
                let most = &mut self.motion.max_motion;
                for j in 0..3 {
                    most[j] = most[j].max((e[j] - h[j]).abs());
                }
            }
            (false, _) => self.at_hold = None,
        }
    }
}

/// `tracker-feed sim`: the plant made, the services opened, the setpoint
/// thread started, the clock run until the end, and the stats written.
pub fn sim(args: &SimCommand) -> Result<()> {
    let config = SimulatedConfig::read(args.sim.config.as_deref())?;
    let plan = args
        .sim
        .scanner
        .flags(config.plant.encoder_rate_hz)
        .schedule(MAX_ENCODER_RATE_HZ)?;
    let plant = config.plant;
    let mut rng = StdRng::seed_from_u64(plant.seed);
    let robot = SyntheticRobot::random(
        &mut rng,
        plant.markers,
        ExitAngle::from_degrees(config.exit_angle_deg)?,
    );
    let joint_space = drive_host::transmissions::JointSpace::new(
        formats::transmissions::read_optional(args.sim.transmissions.as_deref())
            .context("--transmissions")?,
    );
    let mut sim = Simulation::with_faults(robot, plant, &args.sim.faults);
    if let Some(needle) = config.needle.clone() {
        sim = sim.with_needle(needle, plant.seed.wrapping_add(TISSUE_SEED_OFFSET));
    }
    let shared = Arc::new(Mutex::new(Shared {
        sim,
        now_ns: 0,
        target: None,
        holding: false,
        start_ns: 0,
        stops: StopWatch::for_servo(&config.servo),
        motor_trail: std::collections::VecDeque::with_capacity(64),
        marks: drive_host::ReadingMarks::through(joint_space),
    }));
    let stop = Arc::new(AtomicBool::new(false));

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let mut ports = PlantPorts {
        markers: Outbox::<MarkerSample>::open(&node, &services.markers())?,
        joint_states: match plan.encoder_period_ns {
            Some(_) => Some(Outbox::<JointState>::open(&node, &services.joint_states())?),
            None => None,
        },
    };
    let (listening, listening_rx) = std::sync::mpsc::channel();
    let receiver = {
        let (services, shared, stop, wait) = (
            services.clone(),
            shared.clone(),
            stop.clone(),
            args.process.wait,
        );
        let host = drive_host::HostConfig::new(&config.faults, joint_space);
        std::thread::spawn(move || {
            receive_setpoints(&services, wait, host, &shared, &stop, listening)
        })
    };
    if listening_rx.recv().is_err() {
        // The thread ended before it listened: its error is the one to tell.
        return match receiver.join() {
            Ok(Err(e)) => Err(e),
            _ => Err(anyhow::anyhow!("setpoint thread ended before it listened")),
        };
    }
    wait_for_subscribers(&node, &ports.markers, args.sim.wait_for_subscribers)?;

    let mut clock = PlantClock::start(args, &config, &plan, &shared)?;
    shared_types::clock::precise_sleeps();
    let cpu_start = thread_cpu_ns();
    let result = clock.run(args, &plan, &shared, &mut ports, &mut rng);
    stop.store(true, Ordering::Relaxed);
    let side = receiver
        .join()
        .map_err(|_| anyhow::anyhow!("setpoint thread panicked"))??;
    result?;
    let stats = clock.into_stats(args, &*lock(&shared)?, side, placed, cpu_start);
    args.process.write_stats(&stats).context("sim stats")
}

/// The tissue's random source is the plant's seed moved by this, so that
/// the needle's draws do not follow the markers' noise.
const TISSUE_SEED_OFFSET: u64 = 0x6e65_6564_6c65;

/// One send in this many is timed in CPU ([`SendCpu`]).
const CPU_SAMPLE_EVERY: u64 = 16;
/// The first sends, which open the consumers' doorbells, are all timed.
const CPU_TIMED_FIRST: u64 = 64;

/// The CPU the feed's sends take: every one of the first
/// [`CPU_TIMED_FIRST`] (they open the consumers' doorbells), then one in
/// [`CPU_SAMPLE_EVERY`], whose median stands for each of the rest (the two
/// system calls of a thread-CPU reading would otherwise lengthen every hop
/// a send begins; the median, because one sampled send that met a new
/// consumer would weigh sixteen times). What the clock thread spends
/// besides is the plant's simulation.
#[derive(Debug, Default)]
struct SendCpu {
    sends: u64,
    first_ns: u64,
    sampled: Latency,
}

impl SendCpu {
    fn send<R>(&mut self, send: impl FnOnce() -> Result<R>) -> Result<R> {
        let first = self.sends < CPU_TIMED_FIRST;
        let sampled = !first && self.sends % CPU_SAMPLE_EVERY == 0;
        self.sends += 1;
        if !first && !sampled {
            return send();
        }
        let start = thread_cpu_ns();
        let result = send();
        let ns = thread_cpu_ns().saturating_sub(start);
        if first {
            self.first_ns += ns;
        } else {
            self.sampled.record(ns);
        }
        result
    }

    /// The estimate over every send (ns).
    fn total_ns(&self) -> u64 {
        let rest = self.sends.saturating_sub(CPU_TIMED_FIRST);
        let each = match self.sampled.count() {
            0 => 0,
            _ => self.sampled.quantile(0.5),
        };
        self.first_ns + each * rest
    }
}

/// Where the plant publishes.
struct PlantPorts {
    markers: Outbox<MarkerSample>,
    /// With encoders (`encoder_rate_hz` > 0).
    joint_states: Option<Outbox<JointState>>,
}

/// The plant's clock thread: what is due next, and what it has published
/// and measured.
struct PlantClock {
    stats: ProcessStats,
    /// How late each tick woke, against when it was due.
    lateness: Latency,
    card: Scorecard,
    holds: HoldWatch,
    end: Option<u64>,
    /// Each sample with the target seen on its confirmation image, if any.
    timing: TrackerTiming<(FeedSample, Option<nalgebra::Point3<f64>>)>,
    next_encoder: Option<u64>,
    encoder_seq: u64,
    encoders_published: u64,
    /// The drives' fault rules, judging each reading before it goes out.
    faults: drive_host::readings::ReadingWatch,
    send_cpu: SendCpu,
}

impl PlantClock {
    /// The clock from now, with the plant's time set to it.
    fn start(
        args: &SimCommand,
        config: &SimulatedConfig,
        plan: &TrackerSchedule,
        shared: &Mutex<Shared>,
    ) -> Result<Self> {
        let start = monotonic_ns();
        {
            let mut s = lock(shared)?;
            s.now_ns = start;
            s.start_ns = start;
        }
        Ok(Self {
            stats: ProcessStats::new(Process::TrackerFeed),
            lateness: Latency::default(),
            card: Scorecard::new(config.servo.on_target_mm),
            holds: HoldWatch::default(),
            end: args.sim.duration.map(|d| start + (d * 1e9) as u64),
            timing: TrackerTiming::new(
                start,
                plan.tracking_period_ns,
                plan.latency_ns,
                plan.jitter_ns,
                plan.stops_after_ns.map(|s| start + s),
            ),
            next_encoder: plan.encoder_period_ns.map(|_| start),
            encoder_seq: 0,
            encoders_published: 0,
            faults: drive_host::readings::ReadingWatch::new(drive_host::faults::FaultBounds::new(
                &config.faults,
                &config.servo,
            )),
            send_cpu: SendCpu::default(),
        })
    }

    /// Ticks until the duration ends or a stop is asked for.
    fn run(
        &mut self,
        args: &SimCommand,
        plan: &TrackerSchedule,
        shared: &Mutex<Shared>,
        ports: &mut PlantPorts,
        rng: &mut StdRng,
    ) -> Result<()> {
        let spin = args.process.wait == WaitMode::Spin;
        loop {
            let due = [self.next_encoder, self.timing.next_event_ns()]
                .into_iter()
                .flatten()
                .min();
            let Some(due) = due.filter(|d| self.end.is_none_or(|e| *d < e)) else {
                return Ok(());
            };
            if !pace_until(due, spin, &stop_requested) {
                return Ok(());
            }
            let now = monotonic_ns();
            self.lateness.record_between(due, now);
            let mut s = lock(shared)?;
            s.advance_to(now);
            s.trail_motors();
            let (motors, _, joints) = s.truth();
            s.stops.see(motors, Some(joints));
            // Markers first: a sample due now goes out before the encoders'
            // reading of the same tick.
            self.markers_due(args, plan, &mut s, &mut ports.markers, now, rng)?;
            if let Some(out) = ports.joint_states.as_mut() {
                self.encoders_due(plan, &s, out, now)?;
            }
            if let Some((id, p)) = s.target {
                // Against the target where the tissue has pushed it.
                let t_s = now.saturating_sub(s.start_ns) as f64 / 1e9;
                let error_mm = s.sim.score_target(id, &p, t_s);
                self.card.record(id, error_mm, now);
            }
        }
    }

    /// Acquires a sample where one is due and publishes those whose
    /// latency has passed, stamped as `--stamps` says.
    fn markers_due(
        &mut self,
        args: &SimCommand,
        plan: &TrackerSchedule,
        s: &mut Shared,
        markers: &mut Outbox<MarkerSample>,
        now: u64,
        rng: &mut StdRng,
    ) -> Result<()> {
        if self.timing.acquisition_due(now) {
            let mut sample = s.sim.observe(now, rng);
            let image = s.target.and_then(|(_, target)| s.sim.image(now, &target));
            // Stamped once it is ready, as a tracker stamps a frame it
            // has processed: the simulator's own work is not latency.
            sample.t_ns = monotonic_ns();
            let ready = sample.t_ns;
            self.timing.acquired(ready, (sample, image), rng);
        }
        while let Some((sample, image)) = self.timing.deliver(monotonic_ns()) {
            let mut wire = sample.to_wire(0)?;
            wire.set_image_target(image);
            let published = monotonic_ns();
            let stamp = match args.sim.scanner.stamps {
                Stamps::Acquisition => sample.t_ns,
                Stamps::Arrival => published,
            };
            wire.acquired_ns = stamp.saturating_add_signed(plan.stamp_offset_ns);
            wire.source_t_ns = wire.acquired_ns;
            wire.published_ns = published;
            self.send_cpu.send(|| Ok(markers.send(wire)?))?;
            self.stats.published += 1;
        }
        Ok(())
    }

    /// Publishes the encoders' reading where one is due (open loop: the
    /// schedule waits for nobody).
    fn encoders_due(
        &mut self,
        plan: &TrackerSchedule,
        s: &Shared,
        out: &mut Outbox<JointState>,
        now: u64,
    ) -> Result<()> {
        let (Some(tick), Some(period)) = (self.next_encoder, plan.encoder_period_ns) else {
            return Ok(());
        };
        if tick <= now {
            let e = s.sim.encoders();
            let r = s.sim.drives().reading();
            self.next_encoder = Some(tick + period);
            self.holds.see(s.holding, &e);
            if r.silent {
                // The encoders are lost: nothing is sent.
                return Ok(());
            }
            let acquired_ns = monotonic_ns();
            let mut reading = JointState::new(self.encoder_seq, acquired_ns, r.joints);
            reading.drive_flags = r.flags;
            reading.known_mask = (0..3).filter(|j| r.known[*j]).fold(0, |m, j| m | (1 << j));
            self.faults.mark(&mut reading, &s.marks, acquired_ns);
            self.send_cpu.send(|| Ok(out.send(reading)?))?;
            self.encoder_seq += 1;
            self.encoders_published += 1;
        }
        Ok(())
    }

    /// The feed's stats: both threads' hops and CPU, the plant's truth.
    fn into_stats(
        self,
        args: &SimCommand,
        s: &Shared,
        side: SetpointSide,
        placed: transport::placement::Applied,
        cpu_start: u64,
    ) -> ProcessStats {
        let mut stats = self.stats;
        let actual = s.sim.actual();
        stats.set_hop(hop::SETPOINT_TO_PLANT, &side.to_plant);
        stats.set_hop(hop::LOOP, &side.whole_loop);
        stats.set_hop(tracker_feed::service::FEED_LATENESS, &self.lateness);
        let cpu_ns = thread_cpu_ns() - cpu_start + side.cpu_ns;
        let publishing_ns = self.send_cpu.total_ns().min(cpu_ns);
        let tip = s.sim.true_tip();
        stats.placement = Some(placed);
        stats.set_figures(FeedFigures {
            cpu_ns: Some(cpu_ns),
            joint_states_published: Some(self.encoders_published),
            plant: Some(PlantFigures {
                // The sends of markers and joint states (sampled), and the
                // rest: the plant's simulation and its taking of setpoints.
                cpu_publishing_ns: publishing_ns,
                cpu_plant_ns: cpu_ns - publishing_ns,
                truth: self.card.truth(),
                tracking: TrackingFigures {
                    rate_hz: args.sim.scanner.rate,
                    latency_ms: args.sim.scanner.tracking_latency_ms,
                    jitter_ms: args.sim.scanner.tracking_jitter_ms,
                    stamps: args.sim.scanner.stamps.name().to_string(),
                    in_flight_at_end: self.timing.in_flight(),
                },
                holds: self.holds.motion,
                faults: s
                    .sim
                    .drives()
                    .struck()
                    .iter()
                    .map(Struck::figures)
                    .collect(),
                needle_insertions: s.sim.tissue().map(simulator::tissue::Tissue::insertions),
                plant_start_ns: s.start_ns,
                stops: s.stops.records(),
                stops_count: s.stops.count(),
                drive_host: side.host,
                final_tip_scanner_mm: [tip.x, tip.y, tip.z],
                final_joints: FinalJoints {
                    translation_mm: actual.translation_mm,
                    rotation_deg: actual.rotation_rad.to_degrees(),
                    insertion_mm: actual.insertion_mm,
                },
            }),
            ..FeedFigures::default()
        });
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sends_cpu_is_the_first_ones_exactly_then_a_median_for_each_of_the_rest() {
        let mut cpu = SendCpu::default();
        let sends = CPU_TIMED_FIRST + 10 * CPU_SAMPLE_EVERY;
        for i in 0..sends {
            assert_eq!(cpu.send(|| Ok(i)).unwrap(), i, "the send's own result");
        }
        assert_eq!(cpu.sends, sends);
        assert_eq!(cpu.sampled.count(), 10);
        let median = cpu.sampled.quantile(0.5);
        assert_eq!(
            cpu.total_ns(),
            cpu.first_ns + median * 10 * CPU_SAMPLE_EVERY
        );
        // One slow sampled send does not stand for sixteen.
        let mut made_up = SendCpu {
            sends: CPU_TIMED_FIRST + 3 * CPU_SAMPLE_EVERY,
            first_ns: 640,
            ..SendCpu::default()
        };
        for ns in [1_000, 1_000, 900_000] {
            made_up.sampled.record(ns);
        }
        let each = made_up.sampled.quantile(0.5);
        assert!((990..=1_010).contains(&each), "{each}");
        assert_eq!(made_up.total_ns(), 640 + each * 3 * CPU_SAMPLE_EVERY);
        // A failed send is told, and counted.
        let mut failing = SendCpu::default();
        assert!(
            failing
                .send(|| -> Result<()> { anyhow::bail!("gone") })
                .is_err()
        );
        assert_eq!(failing.sends, 1);
    }
}
