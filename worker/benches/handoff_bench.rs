//! The stage handoff: a batch of 8 optimized grasps (`ShmBatch<GraspPayload, 8>`, 17 KiB) from
//! one process to another, through the worker's own iceoryx2 ports (loan, write once, send, ring
//! the receiver's doorbell; the receiver sleeps on its doorbell and reads in place) against the
//! same bytes copied through a Unix domain socket.
//!
//! Latency: ping-pong, one-way = round trip / 2. Throughput: the sender sends as fast as the
//! receiver's buffer allows (iceoryx2: the prior's flow-control window of 64 in flight; socket:
//! the kernel buffer), the receiver acknowledges the last one.
//!
//! `cargo bench -p hugs-worker --bench handoff_bench`

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hugs_schemas::{AttemptSeed, GraspPayload, MAX_JOINTS, ShmBatch};
use hugs_worker::ipc::{Doorbell, Inbox, Outbox, node};

type Batch = ShmBatch<GraspPayload, 8>;
const ROUND_TRIPS: usize = 5_000;
const STREAM: usize = 50_000;
const WINDOW: u64 = 64;

fn batch(i: u64) -> Batch {
    let seed = AttemptSeed {
        scene_index: i as u32,
        attempt_index: 0,
        mode_id: 3,
        prior_id: 3,
        wrist_given: 0,
        _pad: [0; 5],
        seed: i,
        wrist: [[0.5; 7]; 2],
        prior_cpu_s: 0.0,
    };
    let p = GraspPayload {
        attempt: seed,
        n_joints: [24, 0],
        hands_mask: 1,
        outcome: 1,
        wrist: [[[0.1; 7]; 3]; 2],
        qpos: [[[0.2; MAX_JOINTS]; 3]; 2],
        energies: [0.3; 10],
        sim: [0.0; 5],
        iterations: 300,
        sim_mask: 0,
        optimize_time_s: 0.1,
        cpu_s: [0.1, 0.0],
    };
    ShmBatch { job_seq: i, len: 8, last: 0, items: [p; 8] }
}

fn bytes_of(b: &Batch) -> Vec<u8> {
    // The socket carries the same amount of data; its content is irrelevant to the copy cost.
    vec![(b.job_seq & 0xff) as u8; std::mem::size_of::<Batch>()]
}

fn names(tag: &str) -> (String, String, String, String) {
    (
        format!("hugs-bench/{tag}/ping"),
        format!("hugs-bench/{tag}/pong"),
        format!("hugs-bench/{tag}/bell-a"),
        format!("hugs-bench/{tag}/bell-b"),
    )
}

/// The echo side over iceoryx2: returns every batch's job_seq as a pong.
fn iox_echo(tag: &str) -> anyhow::Result<()> {
    let (ping, pong, bell_a, bell_b) = names(tag);
    let n = node(&format!("bench-echo-{}", std::process::id()))?;
    let inbox: Inbox<Batch> = Inbox::open(&n, &ping)?;
    let bell = Doorbell::open(&n, &bell_b)?;
    let out: Outbox<u64> = Outbox::open(&n, &pong, &[bell_a])?;
    while out.send(u64::MAX)? == 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    loop {
        let mut last = None;
        let mut sum = 0u64;
        inbox.drain(|b| {
            sum = sum.wrapping_add(b.items[7].attempt.seed);
            last = Some(b.job_seq);
        })?;
        if let Some(seq) = last {
            std::hint::black_box(sum);
            out.send(seq)?;
            if seq == u64::MAX - 1 {
                return Ok(());
            }
        } else {
            bell.wait(Duration::from_millis(100))?;
        }
    }
}

fn uds_echo(path: &str) -> anyhow::Result<()> {
    let mut s = UnixStream::connect(path)?;
    let mut buf = vec![0u8; std::mem::size_of::<Batch>()];
    loop {
        s.read_exact(&mut buf)?;
        let seq = u64::from_le_bytes(buf[..8].try_into()?);
        s.write_all(&seq.to_le_bytes())?;
        if seq == u64::MAX - 1 {
            return Ok(());
        }
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn bench_iox() -> anyhow::Result<(f64, f64, f64)> {
    let tag = format!("{}", std::process::id());
    let (ping, pong, bell_a, bell_b) = names(&tag);
    let n = node(&format!("bench-main-{}", std::process::id()))?;
    let inbox: Inbox<u64> = Inbox::open(&n, &pong)?;
    let bell = Doorbell::open(&n, &bell_a)?;
    let out: Outbox<Batch> = Outbox::open(&n, &ping, &[bell_b])?;
    let mut child = Command::new(std::env::current_exe()?)
        .env("HUGS_BENCH_ROLE", "iox")
        .env("HUGS_BENCH_TAG", &tag)
        .stdout(Stdio::null())
        .spawn()?;
    // Ready handshake: the echo's hello arrives once it is subscribed.
    let mut hello = false;
    while !hello {
        inbox.drain(|_| hello = true)?;
        bell.wait(Duration::from_millis(10))?;
    }
    let mut lat = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..ROUND_TRIPS as u64 {
        let t = Instant::now();
        out.send(batch(i))?;
        let mut got = false;
        while !got {
            inbox.drain(|s| got |= *s == i)?;
            if !got {
                bell.wait(Duration::from_millis(100))?;
            }
        }
        lat.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
    }
    let t = Instant::now();
    let mut acked = 0u64;
    let mut sent = 0u64;
    let base = ROUND_TRIPS as u64;
    while acked < STREAM as u64 {
        while sent < STREAM as u64 && sent - acked < WINDOW {
            out.send(batch(base + sent))?;
            sent += 1;
        }
        let mut progressed = false;
        inbox.drain(|s| {
            if *s >= base {
                acked = acked.max(*s - base + 1);
                progressed = true;
            }
        })?;
        if !progressed {
            bell.wait(Duration::from_millis(100))?;
        }
    }
    let rate = STREAM as f64 / t.elapsed().as_secs_f64();
    out.send(batch(u64::MAX - 1))?;
    child.wait()?;
    Ok((percentile(&mut lat, 0.5), percentile(&mut lat, 0.99), rate))
}

fn bench_uds() -> anyhow::Result<(f64, f64, f64)> {
    let path = std::env::temp_dir().join(format!("hugs-bench-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener = std::os::unix::net::UnixListener::bind(&path)?;
    let mut child = Command::new(std::env::current_exe()?)
        .env("HUGS_BENCH_ROLE", "uds")
        .env("HUGS_BENCH_TAG", &path)
        .spawn()?;
    let (mut s, _) = listener.accept()?;
    let mut ack = [0u8; 8];
    let mut lat = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..ROUND_TRIPS as u64 {
        let t = Instant::now();
        let mut b = bytes_of(&batch(i));
        b[..8].copy_from_slice(&i.to_le_bytes());
        s.write_all(&b)?;
        s.read_exact(&mut ack)?;
        lat.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
    }
    let t = Instant::now();
    let mut reader = s.try_clone()?;
    let acker = std::thread::spawn(move || -> std::io::Result<()> {
        let mut ack = [0u8; 8];
        for _ in 0..STREAM {
            reader.read_exact(&mut ack)?;
        }
        Ok(())
    });
    for i in 0..STREAM as u64 {
        // Build the message as a sender would, then copy it into the kernel.
        let mut b = bytes_of(&batch(i));
        b[..8].copy_from_slice(&(i + ROUND_TRIPS as u64).to_le_bytes());
        s.write_all(&b)?;
    }
    acker.join().map_err(|_| anyhow::anyhow!("acker panicked"))??;
    let rate = STREAM as f64 / t.elapsed().as_secs_f64();
    let mut b = bytes_of(&batch(0));
    b[..8].copy_from_slice(&(u64::MAX - 1).to_le_bytes());
    s.write_all(&b)?;
    s.read_exact(&mut ack)?;
    child.wait()?;
    let _ = std::fs::remove_file(&path);
    Ok((percentile(&mut lat, 0.5), percentile(&mut lat, 0.99), rate))
}

fn main() -> anyhow::Result<()> {
    if let Ok(role) = std::env::var("HUGS_BENCH_ROLE") {
        let tag = std::env::var("HUGS_BENCH_TAG")?;
        return if role == "iox" { iox_echo(&tag) } else { uds_echo(&tag) };
    }
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return Ok(());
    }
    let size = std::mem::size_of::<Batch>();
    println!("handoff of ShmBatch<GraspPayload, 8> ({size} bytes) between two processes");
    let (p50, p99, rate) = bench_iox()?;
    println!(
        "iceoryx2 (zero-copy, doorbell wake-up): one-way p50 {p50:.1} µs, p99 {p99:.1} µs; {rate:.0} batches/s ({:.0} MB/s)",
        rate * size as f64 / 1e6
    );
    let (p50u, p99u, rateu) = bench_uds()?;
    println!(
        "unix socket (copying):                  one-way p50 {p50u:.1} µs, p99 {p99u:.1} µs; {rateu:.0} batches/s ({:.0} MB/s)",
        rateu * size as f64 / 1e6
    );
    Ok(())
}
