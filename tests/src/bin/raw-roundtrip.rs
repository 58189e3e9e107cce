//! The floor of a coupling round trip: two processes passing a buffer of N f64 back and forth
//! over bare iceoryx2 (one publish–subscribe service and one event service each way, woken by
//! events as the coupler's transport is), with no protocol, header or checks. The ping side
//! starts the pong side as a child, warms up, times `--iterations` round trips and prints one
//! line: `RESULT {"values": N, "iterations": K, "median_us": …, "mean_us": …}`.
//!
//! Usage: raw-roundtrip [--values N] [--iterations K] [--busy-microseconds B]
//! (used by scripts/bench)

use clap::Parser;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

#[derive(Debug, Parser)]
struct Args {
    /// Values (f64) each way.
    #[arg(long, default_value_t = 4000)]
    values: usize,
    /// Timed round trips (after 100 warm-up ones).
    #[arg(long, default_value_t = 2000)]
    iterations: usize,
    /// The echoing side busy-waits this long before each echo, and the time is taken off
    /// the round trip: the pinging side then sleeps as a coupler does while a solver
    /// computes (a process idle for a millisecond wakes more slowly than one idle for
    /// microseconds).
    #[arg(long, default_value_t = 0)]
    busy_microseconds: u64,
    /// Internal: run as the echoing side of the pair named NAME.
    #[arg(long, hide = true)]
    pong: Option<String>,
}

const WAIT: Duration = Duration::from_millis(100);

/// One direction's ports, as seen from the side that sends on `out` and receives on `back`.
struct Ends {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, [f64], ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, [f64], ()>,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    listener: iceoryx2::port::listener::Listener<Ipc>,
    _keep: (Node<Ipc>,),
}

fn ends(name: &str, out: &str, back: &str, values: usize) -> anyhow::Result<Ends> {
    set_log_level(LogLevel::Error);
    let node = NodeBuilder::new().create::<Ipc>()?;
    let data = |dir: &str| -> anyhow::Result<_> {
        Ok(node
            .service_builder(&ServiceName::new(&format!("{name}-{dir}"))?)
            .publish_subscribe::<[f64]>()
            .history_size(0)
            .open_or_create()?)
    };
    let wake = |dir: &str| -> anyhow::Result<_> {
        Ok(node
            .service_builder(&ServiceName::new(&format!("{name}-{dir}-wake"))?)
            .event()
            .open_or_create()?)
    };
    let publisher = data(out)?
        .publisher_builder()
        .initial_max_slice_len(values.max(1))
        .create()?;
    let subscriber = data(back)?.subscriber_builder().create()?;
    let notifier = wake(out)?.notifier_builder().create()?;
    let listener = wake(back)?.listener_builder().create()?;
    Ok(Ends {
        publisher,
        subscriber,
        notifier,
        listener,
        _keep: (node,),
    })
}

impl Ends {
    fn send(&self, payload: &[f64]) -> anyhow::Result<()> {
        let mut sample = self.publisher.loan_slice(payload.len())?;
        sample.payload_mut().copy_from_slice(payload);
        sample.send()?;
        self.notifier.notify()?;
        Ok(())
    }

    /// The next buffer, copied into `into`; `None` after `timeout` without one.
    fn receive(&self, into: &mut Vec<f64>, timeout: Duration) -> anyhow::Result<Option<()>> {
        let start = Instant::now();
        loop {
            if let Some(sample) = self.subscriber.receive()? {
                into.clear();
                into.extend_from_slice(sample.payload());
                return Ok(Some(()));
            }
            if start.elapsed() > timeout {
                return Ok(None);
            }
            self.listener.timed_wait(|_| {}, WAIT)?;
        }
    }
}

fn pong(name: &str, values: usize, busy: Duration) -> anyhow::Result<()> {
    let ends = ends(name, "back", "out", values)?;
    let mut buffer = Vec::with_capacity(values);
    while ends
        .receive(&mut buffer, Duration::from_secs(30))?
        .is_some()
    {
        if buffer.is_empty() {
            break;
        }
        fsi_tests::model::busy_wait(Instant::now(), busy);
        ends.send(&buffer)?;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(name) = &args.pong {
        return pong(
            name,
            args.values,
            Duration::from_micros(args.busy_microseconds),
        );
    }
    let name = format!("fsi-raw-roundtrip-{}", std::process::id());
    let ends = ends(&name, "out", "back", args.values)?;
    let mut child = std::process::Command::new(std::env::current_exe()?)
        .args(["--pong", &name, "--values", &args.values.to_string()])
        .args(["--busy-microseconds", &args.busy_microseconds.to_string()])
        .spawn()?;
    let payload: Vec<f64> = (0..args.values).map(|i| i as f64).collect();
    let mut buffer = Vec::with_capacity(args.values);
    // Until the child has connected, a message without a subscriber is lost: resend.
    let connected = Instant::now();
    loop {
        ends.send(&payload)?;
        if ends
            .receive(&mut buffer, Duration::from_millis(20))?
            .is_some()
        {
            break;
        }
        anyhow::ensure!(
            connected.elapsed() < Duration::from_secs(20),
            "the echo process did not answer within 20 s"
        );
    }
    let mut times = Vec::with_capacity(args.iterations);
    for i in 0..100 + args.iterations {
        let start = Instant::now();
        ends.send(&payload)?;
        anyhow::ensure!(
            ends.receive(&mut buffer, Duration::from_secs(10))?
                .is_some(),
            "no echo within 10 s"
        );
        anyhow::ensure!(buffer.len() == args.values, "echo of the wrong length");
        if i >= 100 {
            times.push(start.elapsed().as_secs_f64() * 1e6 - args.busy_microseconds as f64);
        }
    }
    ends.send(&[])?;
    child.wait()?;
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "RESULT {{\"values\": {}, \"iterations\": {}, \"median_us\": {median:.2}, \"mean_us\": {mean:.2}}}",
        args.values, args.iterations
    );
    Ok(())
}
