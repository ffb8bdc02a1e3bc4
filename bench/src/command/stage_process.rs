//! `guidance bench-stage`: one stage of a benchmark run as a process of
//! its own, as the driver starts it.

use super::*;

/// One stage's flags, as the driver writes them (`transport::command_line`)
/// and the stage process parses them.
#[derive(clap::Args, serde::Serialize)]
pub struct StageArgs {
    #[arg(long, value_enum)]
    pub(super) role: Role,
    #[arg(long, value_enum)]
    pub(super) transport: Transport,
    #[arg(long, value_enum)]
    pub(super) wait: WaitMode,
    #[arg(long)]
    pub(super) prefix: String,
    #[arg(long)]
    pub(super) socket_dir: PathBuf,
    #[arg(long)]
    pub(super) tcp_port_base: u16,
    #[arg(long)]
    pub(super) rate: f64,
    #[arg(long)]
    pub(super) duration: f64,
    #[arg(long)]
    pub(super) markers: usize,
    #[arg(long, default_value_t = 0)]
    pub(super) subscribers: usize,
    #[arg(long)]
    pub(super) cpu: Option<usize>,
    #[arg(long)]
    pub(super) fifo_priority: Option<u8>,
    #[arg(long)]
    pub(super) stats: PathBuf,
}

/// `guidance bench-stage`: one stage, as a process.
pub fn stage_process(args: &StageArgs) -> Result<()> {
    let placed = placement::apply(ProcessPlacement {
        cpu: args.cpu,
        fifo_priority: args.fifo_priority,
    })?;
    let setup = Setup::new(args.markers)?;
    let endpoints = Endpoints {
        services: Services::new(&args.prefix),
        socket_dir: args.socket_dir.clone(),
        tcp_port_base: args.tcp_port_base,
    };
    let shape = RunShape {
        plan: FeedPlan {
            rate_hz: args.rate,
            duration_s: args.duration,
        },
        extra_subscribers: args.subscribers,
    };
    let name = args.role.name();
    let (wait, blocking) = (args.wait, args.transport.blocking_wait());
    let mut stats = match args.transport {
        _ if args.role == Role::RawEcho => {
            let mut stats = ProcessStats::new(Process::RawEcho);
            stats.published = raw::echo(&endpoints.services)?;
            stats
        }
        Transport::Iceoryx2Socket | Transport::Iceoryx2Listener => roles::run(
            IoxStage::<ipc::Service>::new(&endpoints, name, wait, blocking)?,
            args.role,
            &setup,
            shape,
        )?,
        Transport::Iceoryx2 => roles::run(
            IoxStage::<Events>::new(&endpoints, name, wait, blocking)?,
            args.role,
            &setup,
            shape,
        )?,
        Transport::Uds => roles::run(SocketLink::uds(&endpoints, wait), args.role, &setup, shape)?,
        Transport::Tcp => roles::run(SocketLink::tcp(&endpoints, wait), args.role, &setup, shape)?,
        Transport::Crossbeam => {
            bail!("crossbeam connects threads of one process, not stage processes")
        }
    };
    stats.placement = Some(placed);
    stats
        .write(&args.stats)
        .with_context(|| format!("write {}", args.stats.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stages_flags_round_trip_through_their_command_line() {
        transport::command_line::round_trip(&StageArgs {
            role: Role::RawEcho,
            transport: Transport::Iceoryx2Listener,
            wait: WaitMode::Adaptive,
            prefix: "nb-bench".into(),
            socket_dir: "/tmp/nb-bench".into(),
            tcp_port_base: 40_000,
            rate: 1000.0,
            duration: 2.5,
            markers: 8,
            subscribers: 2,
            cpu: Some(1),
            fifo_priority: Some(50),
            stats: "/tmp/nb-bench/echo.stats.json".into(),
        })
        .unwrap();
    }
}
