//! `guidance certs`: issues the certificates of OpenIGTLink over TLS into a
//! new directory, keys readable by their owner alone, and says what goes
//! where.

use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use guidance::certs::{CertsSpec, Issued, issue, stunnel_client_conf};

#[derive(Args)]
pub struct CertsArgs {
    /// A new directory for the files (it must not hold certificates yet).
    #[arg(long)]
    out: PathBuf,
    /// The robot's host name or address as the clients reach it: the
    /// server certificate's name, which their stunnel checks.
    #[arg(long)]
    robot_host: String,
    /// An operator's common name (`alice` or `CN=alice`); repeat for more.
    /// Name each in `[security] operators` of the robot configuration.
    #[arg(long, value_name = "CN")]
    operator: Vec<String>,
    /// A viewer's common name; repeat for more.
    #[arg(long, value_name = "CN")]
    viewer: Vec<String>,
    /// How long the certificates are valid (days): short, so that a lost
    /// key does not open the robot for long.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=825))]
    days: u32,
    /// The robot's TLS port, for the clients' stunnel configurations.
    #[arg(long, default_value_t = 18944)]
    robot_port: u16,
    /// The plaintext port on each client's loopback that its OpenIGTLink
    /// software connects to, in its stunnel configuration.
    #[arg(long, default_value_t = 18944)]
    local_port: u16,
}

pub fn issue_certs(args: &CertsArgs) -> Result<()> {
    if args.operator.is_empty() && args.viewer.is_empty() {
        bail!("no client: give --operator CN (and --viewer CN) for each who connects");
    }
    let now_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .context("the system clock is before 1970")?
        .as_secs() as i64;
    let issued = issue(&CertsSpec {
        robot_host: args.robot_host.clone(),
        operators: args.operator.clone(),
        viewers: args.viewer.clone(),
        // A minute back: a client whose clock is a little behind still
        // takes them.
        not_before_s: now_s - 60,
        valid_days: args.days,
    })?;
    if args.out.join("ca.pem").exists() {
        bail!(
            "{} already holds certificates (ca.pem): give a new --out, so that no CA is lost or mixed",
            args.out.display()
        );
    }
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    for i in &issued {
        write(
            &args.out.join(format!("{}.pem", i.stem)),
            &i.cert_pem,
            0o644,
        )?;
        if let Some(key) = &i.key_pem {
            write(&args.out.join(format!("{}.key", i.stem)), key, 0o600)?;
        }
    }
    let clients: Vec<&Issued> = issued.iter().skip(2).collect();
    for c in &clients {
        let conf = stunnel_client_conf(c, &args.robot_host, args.local_port, args.robot_port);
        write(
            &args.out.join(format!("{}.stunnel.conf", c.stem)),
            &conf,
            0o644,
        )?;
    }
    say(args, &clients);
    Ok(())
}

fn write(path: &Path, text: &str, mode: u32) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

fn say(args: &CertsArgs, clients: &[&Issued]) {
    let out = args.out.display();
    println!(
        "guidance certs: in {out}, valid {} days: ca.pem; robot.pem, robot.key (for {})",
        args.days, args.robot_host
    );
    for c in clients {
        let role = if c.operator { "operator" } else { "viewer" };
        println!(
            "  {role} CN={}: {stem}.pem, {stem}.key, {stem}.stunnel.conf",
            c.common_name,
            stem = c.stem
        );
    }
    let operators: Vec<String> = clients
        .iter()
        .filter(|c| c.operator)
        .map(|c| format!("\"CN={}\"", c.common_name))
        .collect();
    println!("On the robot: robot.pem, robot.key and ca.pem, and in its configuration:");
    println!("  [security]\n  operators = [{}]", operators.join(", "));
    println!(
        "  guidance run --igtl --igtl-control --bind ADDRESS --igtl-tls-cert {out}/robot.pem --igtl-tls-key {out}/robot.key --igtl-tls-client-ca {out}/ca.pem …"
    );
    println!(
        "On each client's computer: its .pem, .key and .stunnel.conf with ca.pem; `stunnel NAME.stunnel.conf`; then connect to 127.0.0.1:{}",
        args.local_port
    );
}
