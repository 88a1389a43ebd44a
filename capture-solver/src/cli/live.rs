//! `capture-solver live`: the processors of `process` fed from a socket, frame by frame.
//!
//! Centroid frames come in over TCP or UDP (see [`crate::io::live`] for the wire format),
//! one take per run. Each frame is reconstructed as it arrives (the chunking of `process`,
//! σ given), labelled with a short look-behind and no look-ahead
//! ([`super::track::live_chain`]), solved (IK warm-started from the previous frame) and
//! handed to the subscribers as one JSON line, through a bounded queue: when a subscriber
//! is slow the queue fills and frames are dropped and counted, never waited for. The
//! latency of each frame published (from the moment its message was read to the moment its
//! line was written to every subscriber) is summed up at the end as percentiles.
//!
//! `live-send` replays a `.cst` take at its rate and `live-subscribe` reads and counts what
//! is published: together they are the loopback test and benchmark.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

use super::process::ProcessConfig;
use super::track::{self, CleanStages};
use crate::io::{self, live as wire};
use crate::pipeline::Processor;
use crate::reconstruct::labelled::PointFrame;
use crate::reconstruct::pipeline::{FrameReconstructor, Mode};
use crate::skeleton::ik::{IkConfig, Solver};
use crate::skeleton::Skeleton;
use crate::take::{CentroidFrame, TakeInfo};
use crate::track::label::LabelModel;
use crate::track::take::MarkerTake;

/// Schema of the first line a subscriber reads.
pub const SCHEMA: &str = "capture-solver/live/v1";
/// Schema of `--stats`.
pub const STATS_SCHEMA: &str = "capture-solver/live-stats/v1";
/// Frames the receiver may be ahead of the processing (then TCP pushes back on the sender).
const RECEIVE_QUEUE: usize = 1024;
/// Longest run of frame numbers missing from a feed (lost datagrams) that is bridged with
/// empty frames, seconds; a longer jump is taken for a corrupt frame number.
const MAX_MISSING_SECS: f64 = 1.0;

/// `live` arguments.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example (three shells, loopback):\n  capture-solver live --listen 127.0.0.1:9870 --publish 127.0.0.1:9871 --rig demo-out/rig_calibrated.json \\\n    --model demo-out/model.json --skeleton demo-out/skeleton.json --config demo-out/settings.toml --sigma-px 0.2 --stats live.json\n  capture-solver live-subscribe --from 127.0.0.1:9871\n  capture-solver live-send --take demo-out/centroids.cst --to 127.0.0.1:9870"
)]
pub struct LiveArgs {
    /// Address centroid frames come in on (TCP; UDP with --udp); port 0 picks a free one
    /// (printed).
    #[arg(long)]
    pub listen: String,
    /// Receive datagrams (UDP) instead of a TCP stream.
    #[arg(long)]
    pub udp: bool,
    /// Address subscribers connect to (TCP) for labelled points and joint angles, one JSON
    /// line per frame; port 0 picks a free one (printed).
    #[arg(long)]
    pub publish: String,
    /// Camera rig (rig.json).
    #[arg(long)]
    pub rig: PathBuf,
    /// Labelling model (`label-train`'s model.json).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The subject's skeleton (skeleton.json): labels when there is no model, and is solved
    /// (IK) on each frame.
    #[arg(long)]
    pub skeleton: Option<PathBuf>,
    /// Settings (`process`'s TOML config: [reconstruct], [track], [label], [solve.ik] are
    /// used; gap filling and the filter need frames ahead and do not run live).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Centroid noise per image axis, pixels (σ cannot be estimated without look-ahead);
    /// default: the config's [reconstruct] sigma_px, else 0.2.
    #[arg(long)]
    pub sigma_px: Option<f64>,
    /// Look-behind of the labelling, seconds: the labels of this span seed each frame's.
    #[arg(long, default_value_t = DEFAULT_BEHIND_SECS)]
    pub behind_secs: f64,
    /// Frames the queue to the subscribers holds; when it is full a frame is dropped (and
    /// counted) instead of waited for.
    #[arg(long, default_value_t = 64)]
    pub queue_frames: usize,
    /// UDP: the take is over after this many seconds without a datagram (or at the end
    /// message).
    #[arg(long, default_value_t = 5.0)]
    pub idle_secs: f64,
    /// Write the counts and latency percentiles here (JSON).
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

/// Default of [`LiveArgs::behind_secs`].
pub const DEFAULT_BEHIND_SECS: f64 = 0.05;
/// σ used when neither `--sigma-px` nor the config gives one, pixels.
pub const DEFAULT_SIGMA_PX: f64 = 0.2;

/// `live-send` arguments.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver live-send --take demo-out/centroids.cst --to 127.0.0.1:9870 --rate 120"
)]
pub struct LiveSendArgs {
    /// Centroid take (.cst) to replay.
    #[arg(long)]
    pub take: PathBuf,
    /// Address of `live --listen`.
    #[arg(long)]
    pub to: String,
    /// Send datagrams (UDP) instead of a TCP stream.
    #[arg(long)]
    pub udp: bool,
    /// Frames per second; default: the take's rate; 0: as fast as the receiver takes them.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Send only the first this many frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Seconds to keep trying to connect (TCP) while `live` starts.
    #[arg(long, default_value_t = 10.0)]
    pub connect_secs: f64,
}

/// `live-subscribe` arguments.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver live-subscribe --from 127.0.0.1:9871 --out frames.jsonl"
)]
pub struct LiveSubscribeArgs {
    /// Address of `live --publish`.
    #[arg(long)]
    pub from: String,
    /// Write every line received here (JSON lines).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Wait this many seconds after connecting before reading (a slow consumer).
    #[arg(long, default_value_t = 0.0)]
    pub stall_secs: f64,
    /// Seconds to keep trying to connect while `live` starts.
    #[arg(long, default_value_t = 10.0)]
    pub connect_secs: f64,
}

/// What the receiver hands the processing.
enum Input {
    Header(TakeInfo),
    Frame(CentroidFrame, Instant),
    Error(anyhow::Error),
}

/// What the processing hands the publisher.
enum Output {
    Header(String),
    Frame(String, Instant),
}

/// What the publisher counted.
#[derive(Default)]
struct Published {
    latencies_us: Vec<f64>,
    without_subscriber: usize,
    subscribers: usize,
    subscribers_lost: usize,
}

/// Percentiles of a sample, microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Values counted.
    pub count: usize,
    /// Median.
    pub p50: Option<f64>,
    /// 90th percentile.
    pub p90: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
    /// Largest.
    pub max: Option<f64>,
    /// Mean.
    pub mean: Option<f64>,
}

impl Percentiles {
    /// Nearest-rank percentiles of `values`.
    pub fn of(values: &[f64]) -> Self {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let at = |p: f64| {
            (n > 0).then(|| {
                let rank = ((p * n as f64).ceil() as usize).clamp(1, n);
                v[rank - 1]
            })
        };
        Self {
            count: n,
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: v.last().copied(),
            mean: (n > 0).then(|| v.iter().sum::<f64>() / n as f64),
        }
    }
}

/// The figures of a run (`--stats`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveStats {
    /// [`STATS_SCHEMA`].
    pub schema: &'static str,
    /// `tcp` or `udp`.
    pub transport: &'static str,
    /// Frame rate of the take, Hz.
    pub rate_hz: f64,
    /// Cameras of the take.
    pub cameras: usize,
    /// Frames read from the socket.
    pub frames_received: usize,
    /// Frame numbers skipped by the feed (lost datagrams), bridged with empty frames.
    pub frames_missing: usize,
    /// Frames that came after a later one (or twice), ignored.
    pub frames_late: usize,
    /// Frames written to the subscribers.
    pub frames_published: usize,
    /// Frames dropped because the queue to the subscribers was full.
    pub frames_dropped: usize,
    /// Frames processed while no subscriber was connected.
    pub frames_without_subscriber: usize,
    /// Subscribers that connected, and that were lost (write failed).
    pub subscribers: usize,
    /// Subscribers whose connection failed.
    pub subscribers_lost: usize,
    /// Labelling look-behind, seconds.
    pub behind_secs: f64,
    /// Frames the queue to the subscribers holds.
    pub queue_frames: usize,
    /// Receive → written to every subscriber, µs, over the frames published.
    pub latency_us: Percentiles,
    /// Receive → the frame's line queued (reconstruct, label, IK), µs, over every frame.
    pub processing_us: Percentiles,
}

/// Runs `live`.
pub fn run(args: &LiveArgs) -> Result<()> {
    let config = match &args.config {
        Some(p) => ProcessConfig::load(p)?,
        None => ProcessConfig::default(),
    };
    let rig = super::load_rig(&args.rig)?;
    let model = args
        .model
        .as_deref()
        .map(|p| -> Result<LabelModel> {
            LabelModel::from_json(&io::read_text(p)?).with_context(|| format!("{}", p.display()))
        })
        .transpose()?;
    let skeleton = args
        .skeleton
        .as_deref()
        .map(|p| -> Result<Skeleton> {
            Skeleton::from_json(&io::read_text(p)?).with_context(|| format!("{}", p.display()))
        })
        .transpose()?;
    config.track.config()?;
    config.label.validate()?;
    let ik = config.solve.ik.config();
    if ik.max_iterations == 0 {
        bail!("IK setting max_iterations must be at least 1");
    }
    if args.queue_frames == 0 {
        bail!("--queue-frames must be at least 1");
    }
    if !(args.idle_secs.is_finite() && args.idle_secs > 0.0) {
        bail!("--idle-secs must be positive, got {}", args.idle_secs);
    }
    let mut settings = config.reconstruct.clone();
    settings.sigma_px = Some(
        args.sigma_px
            .or(settings.sigma_px)
            .unwrap_or(DEFAULT_SIGMA_PX),
    );
    let stages = CleanStages {
        model: model.as_ref(),
        skeleton: skeleton.as_ref(),
        label: config.label.clone(),
        track: config.track.clone(),
        fill: config.fill.clone(),
        filter: config.filter.clone(),
        track_anonymous: false,
        window_secs: 0.0,
        swaps: std::cell::RefCell::default(),
        fits: std::cell::RefCell::default(),
        fill_report: std::cell::RefCell::default(),
    };
    let transport = if args.udp { "udp" } else { "tcp" };
    let input = if args.udp {
        let s = UdpSocket::bind(&args.listen)
            .with_context(|| format!("binding UDP --listen {}", args.listen))?;
        s.set_read_timeout(Some(Duration::from_secs_f64(args.idle_secs)))?;
        Listener::Udp(s)
    } else {
        Listener::Tcp(
            TcpListener::bind(&args.listen)
                .with_context(|| format!("binding TCP --listen {}", args.listen))?,
        )
    };
    let publish = TcpListener::bind(&args.publish)
        .with_context(|| format!("binding --publish {}", args.publish))?;
    println!(
        "live: listening for centroid frames on {transport} {}, publishing on tcp {}",
        input.local_addr()?,
        publish.local_addr()?
    );
    std::io::stdout().flush().ok();
    // The stages run on every frame: their per-run summaries would flood the output.
    super::progress::set_quiet(true);

    let (in_tx, in_rx) = mpsc::sync_channel::<Input>(RECEIVE_QUEUE);
    let (out_tx, out_rx) = mpsc::sync_channel::<Output>(args.queue_frames);
    let receiver = std::thread::spawn(move || receive(input, &in_tx));
    let publisher = std::thread::spawn(move || publish_frames(&publish, &out_rx));
    let mut counts = Counts::default();
    let processed = process_frames(
        &in_rx,
        &out_tx,
        &rig,
        &args.rig,
        &settings,
        &stages,
        skeleton.as_ref(),
        &ik,
        args.behind_secs,
        &mut counts,
    );
    drop(out_tx);
    drop(in_rx);
    let published = publisher
        .join()
        .map_err(|_| anyhow::anyhow!("the publisher stopped unexpectedly"))?;
    let received = receiver
        .join()
        .map_err(|_| anyhow::anyhow!("the receiver stopped unexpectedly"))?;
    processed?;
    let (info, processing_us) = (
        counts.info.take(),
        std::mem::take(&mut counts.processing_us),
    );
    let Some(info) = info else {
        bail!("live: no take came in on {} {}", transport, args.listen);
    };
    let stats = LiveStats {
        schema: STATS_SCHEMA,
        transport,
        rate_hz: info.rate_hz,
        cameras: info.cameras.len(),
        frames_received: received,
        frames_missing: counts.missing,
        frames_late: counts.late,
        frames_published: published.latencies_us.len(),
        frames_dropped: counts.dropped,
        frames_without_subscriber: published.without_subscriber,
        subscribers: published.subscribers,
        subscribers_lost: published.subscribers_lost,
        behind_secs: args.behind_secs,
        queue_frames: args.queue_frames,
        latency_us: Percentiles::of(&published.latencies_us),
        processing_us: Percentiles::of(&processing_us),
    };
    let fmt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
    println!(
        "live: {} frames received, {} published, {} dropped (queue full), {} without a subscriber, {} missing",
        stats.frames_received,
        stats.frames_published,
        stats.frames_dropped,
        stats.frames_without_subscriber,
        stats.frames_missing
    );
    println!(
        "live: latency receive → sent p50 {} µs, p90 {} µs, p99 {} µs, max {} µs",
        fmt(stats.latency_us.p50),
        fmt(stats.latency_us.p90),
        fmt(stats.latency_us.p99),
        fmt(stats.latency_us.max)
    );
    if let Some(path) = &args.stats {
        let text = serde_json::to_string_pretty(&stats).context("serialising the stats")?;
        io::write_text_atomic(path, &format!("{text}\n"))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Where frames come in.
enum Listener {
    Tcp(TcpListener),
    Udp(UdpSocket),
}

impl Listener {
    fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        match self {
            Self::Tcp(l) => l.local_addr(),
            Self::Udp(s) => s.local_addr(),
        }
    }
}

/// Reads one take from the socket, handing the header and each frame (with the time its
/// message was read) on; returns the frames read.
fn receive(input: Listener, tx: &SyncSender<Input>) -> usize {
    let mut frames = 0usize;
    let r = (|| -> Result<()> {
        match input {
            Listener::Tcp(l) => {
                let (stream, peer) = l.accept().context("accepting the sender")?;
                stream.set_nodelay(true).ok();
                let what = format!("tcp {peer}");
                let mut stream = BufReader::new(stream);
                let info = wire::read_header(&mut stream, &what)?;
                if tx.send(Input::Header(info.clone())).is_err() {
                    return Ok(());
                }
                let mut buf = Vec::new();
                loop {
                    let what = format!("{what} message {}", frames + 1);
                    let Some(f) = wire::read_frame(&mut stream, &info, &what, &mut buf)? else {
                        return Ok(());
                    };
                    frames += 1;
                    if tx.send(Input::Frame(f, Instant::now())).is_err() {
                        return Ok(());
                    }
                }
            }
            Listener::Udp(s) => {
                let mut buf = vec![0_u8; wire::MAX_DATAGRAM_BYTES + 1];
                let mut info = None;
                loop {
                    let (n, peer) = match s.recv_from(&mut buf) {
                        Ok(r) => r,
                        Err(e)
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) =>
                        {
                            if info.is_none() {
                                continue;
                            }
                            return Ok(());
                        }
                        Err(e) => return Err(e).context("receiving a datagram"),
                    };
                    let at = Instant::now();
                    let what = format!("udp {peer} datagram {}", frames + 1);
                    let Some(info) = &info else {
                        let header = wire::read_header(&buf[..n], &what)?;
                        info = Some(header.clone());
                        if tx.send(Input::Header(header)).is_err() {
                            return Ok(());
                        }
                        continue;
                    };
                    let Some(f) = wire::decode_datagram(&buf[..n], info, &what)? else {
                        return Ok(());
                    };
                    frames += 1;
                    if tx.send(Input::Frame(f, at)).is_err() {
                        return Ok(());
                    }
                }
            }
        }
    })();
    if let Err(e) = r {
        tx.send(Input::Error(e)).ok();
    }
    frames
}

/// Counts of the processing.
#[derive(Default)]
struct Counts {
    info: Option<TakeInfo>,
    missing: usize,
    late: usize,
    dropped: usize,
    processing_us: Vec<f64>,
}

/// The per-frame IK: the skeleton's markers from the labelled frame, solved from the
/// previous frame's solution (cold on the first frame or after a frame without markers).
struct LiveSolve<'a> {
    skeleton: &'a Skeleton,
    solver: Solver<'a>,
    previous: Option<Vec<f64>>,
    expected: Option<f64>,
    frame: usize,
}

impl<'a> LiveSolve<'a> {
    fn new(skeleton: &'a Skeleton, ik: &'a IkConfig) -> Self {
        Self {
            skeleton,
            solver: Solver::new(skeleton, ik),
            previous: None,
            expected: None,
            frame: 0,
        }
    }

    /// Solves the frame; `None` when none of its markers is the skeleton's.
    fn solve(&mut self, take: &MarkerTake) -> Option<(Vec<f64>, Option<f64>)> {
        let count = self.skeleton.markers.len();
        let mut positions = vec![None; count];
        let mut filled = vec![false; count];
        let mut used = 0;
        for m in 0..take.markers() {
            let name = &take.names[m];
            if crate::track::unnamed::is_unnamed(name) {
                continue;
            }
            let base = name.rsplit_once(':').map_or(name.as_str(), |(_, b)| b);
            if let (Some(s), Some(p)) = (self.skeleton.marker(base), take.position(m, 0)) {
                positions[s] = Some(p);
                filled[s] = take.provenance(m, 0).fill_method().is_some();
                used += 1;
            }
        }
        self.frame += 1;
        if used == 0 {
            self.previous = None;
            self.expected = None;
            return None;
        }
        let (q, report) = self.solver.solve_frame_expecting(
            self.frame - 1,
            &positions,
            &filled,
            self.previous.as_deref(),
            self.expected,
        );
        self.expected = report.rms_m;
        self.previous = Some(q.clone());
        Some((q, report.rms_m))
    }
}

/// The processing loop: reconstruct, label and solve each frame, queue its line.
#[allow(clippy::too_many_arguments)] // the run's parts, each borrowed once
fn process_frames(
    rx: &Receiver<Input>,
    tx: &SyncSender<Output>,
    rig: &calibration::CameraRig,
    rig_path: &Path,
    settings: &super::stages::ReconstructArgs,
    stages: &CleanStages,
    skeleton: Option<&Skeleton>,
    ik: &IkConfig,
    behind_secs: f64,
    counts: &mut Counts,
) -> Result<()> {
    let Ok(first) = rx.recv() else {
        return Ok(());
    };
    let info = match first {
        Input::Header(info) => info,
        Input::Error(e) => return Err(e),
        Input::Frame(..) => bail!("live: a frame came before the take's header"),
    };
    crate::reconstruct::labelled::camera_map(rig, &info)
        .with_context(|| format!("the take's cameras against {}", rig_path.display()))?;
    counts.info = Some(info.clone());
    let mut chain = track::live_chain(stages, info.rate_hz, behind_secs)?;
    let mut solve = skeleton.map(|s| LiveSolve::new(s, ik));
    let coordinates = skeleton.map(Skeleton::dof_names).unwrap_or_default();
    let header = serde_json::json!({
        "schema": SCHEMA,
        "rate_hz": info.rate_hz,
        "cameras": info.cameras,
        "coordinates": coordinates,
    });
    if tx.send(Output::Header(header.to_string())).is_err() {
        bail!("live: the publisher stopped");
    }
    let mut reconstructor: Option<FrameReconstructor> = None;
    let mut names: Vec<String> = Vec::new();
    let mut next: Option<u32> = None;
    let max_missing = (MAX_MISSING_SECS * info.rate_hz).ceil() as u32;
    for msg in rx {
        let (frame, received) = match msg {
            Input::Frame(f, at) => (f, at),
            Input::Error(e) => return Err(e),
            Input::Header(_) => bail!("live: a second header within the take"),
        };
        if next.is_some_and(|n| frame.frame < n) {
            counts.late += 1;
            continue;
        }
        if let Some(n) = next {
            let gap = frame.frame - n;
            if gap > max_missing {
                bail!(
                    "live: frame {} after frame {}: more than {MAX_MISSING_SECS} s of frames missing (a corrupt frame number?)",
                    frame.frame,
                    n - 1
                );
            }
            for k in n..frame.frame {
                counts.missing += 1;
                let empty = CentroidFrame::from_cameras(k, vec![Vec::new(); info.cameras.len()]);
                // Bridged so that the stages see consecutive frames; not published.
                step(
                    &empty,
                    &info,
                    rig,
                    settings,
                    &mut reconstructor,
                    &mut names,
                    &mut chain,
                )?;
            }
        }
        next = Some(frame.frame + 1);
        let out = step(
            &frame,
            &info,
            rig,
            settings,
            &mut reconstructor,
            &mut names,
            &mut chain,
        )?;
        for take in out {
            let line = frame_line(&take, solve.as_mut());
            counts
                .processing_us
                .push(received.elapsed().as_secs_f64() * 1e6);
            match tx.try_send(Output::Frame(line, received)) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => counts.dropped += 1,
                Err(TrySendError::Disconnected(_)) => bail!("live: the publisher stopped"),
            }
        }
    }
    chain.finish()?;
    Ok(())
}

/// Reconstructs and labels one frame; returns what the chain hands on (one frame).
fn step(
    frame: &CentroidFrame,
    info: &TakeInfo,
    rig: &calibration::CameraRig,
    settings: &super::stages::ReconstructArgs,
    reconstructor: &mut Option<FrameReconstructor>,
    names: &mut Vec<String>,
    chain: &mut crate::pipeline::Chain<'_, anyhow::Error>,
) -> Result<Vec<MarkerTake>> {
    if reconstructor.is_none() && !frame.centroids.is_empty() {
        // `auto` is decided on the first frame with centroids.
        let labelled = frame.centroids.iter().filter(|c| c.label.is_some()).count();
        let mode = settings.mode(|| Ok(labelled as f64 / frame.centroids.len() as f64))?;
        *names = match mode {
            Mode::Labelled => info.labels.clone(),
            Mode::Unlabelled => Vec::new(),
        };
        *reconstructor = Some(
            FrameReconstructor::new(rig, info, &settings.config(mode))
                .map_err(|e| anyhow::anyhow!("live: {e}"))?,
        );
    }
    let points = match reconstructor.as_mut() {
        Some(r) => r.push(frame),
        None => PointFrame::new(frame.frame),
    };
    let run = crate::track::cloud::take_from_point_frames(&[points], names.clone(), info.rate_hz);
    chain.push(run)
}

/// One frame as the JSON line subscribers read.
fn frame_line(take: &MarkerTake, solve: Option<&mut LiveSolve>) -> String {
    use std::fmt::Write as _;
    let mut line = String::with_capacity(64 + 48 * take.markers());
    let _ = write!(line, "{{\"frame\":{},\"markers\":{{", take.first_frame);
    let mut first = true;
    for m in 0..take.markers() {
        let Some(p) = take.position(m, 0) else {
            continue;
        };
        if !first {
            line.push(',');
        }
        first = false;
        let name = serde_json::Value::from(take.names[m].as_str());
        let _ = write!(line, "{name}:[{},{},{}]", p.x, p.y, p.z);
    }
    line.push('}');
    if let Some(s) = solve {
        match s.solve(take) {
            Some((q, rms)) => {
                let q: Vec<String> = q.iter().map(f64::to_string).collect();
                let _ = write!(line, ",\"q\":[{}]", q.join(","));
                if let Some(r) = rms {
                    let _ = write!(line, ",\"ik_rms_mm\":{}", r * 1e3);
                }
            }
            None => line.push_str(",\"q\":null"),
        }
    }
    line.push_str("}\n");
    line
}

/// The publisher: accepts subscribers, writes each line to every one of them, and measures
/// each frame's latency once written.
fn publish_frames(listener: &TcpListener, rx: &Receiver<Output>) -> Published {
    let mut out = Published::default();
    let mut subscribers: Vec<TcpStream> = Vec::new();
    let mut header: Option<String> = None;
    listener.set_nonblocking(true).ok();
    let accept =
        |subscribers: &mut Vec<TcpStream>, header: &Option<String>, out: &mut Published| {
            while let Ok((s, _)) = listener.accept() {
                s.set_nonblocking(false).ok();
                s.set_nodelay(true).ok();
                let mut s = s;
                if let Some(h) = header {
                    if s.write_all(format!("{h}\n").as_bytes()).is_err() {
                        out.subscribers_lost += 1;
                        continue;
                    }
                }
                out.subscribers += 1;
                subscribers.push(s);
            }
        };
    loop {
        accept(&mut subscribers, &header, &mut out);
        match rx.recv_timeout(Duration::from_millis(5)) {
            Ok(Output::Header(h)) => {
                let line = format!("{h}\n");
                let before = subscribers.len();
                subscribers.retain_mut(|s| s.write_all(line.as_bytes()).is_ok());
                out.subscribers_lost += before - subscribers.len();
                header = Some(h);
            }
            Ok(Output::Frame(line, received)) => {
                if subscribers.is_empty() {
                    out.without_subscriber += 1;
                    continue;
                }
                let before = subscribers.len();
                subscribers.retain_mut(|s| s.write_all(line.as_bytes()).is_ok());
                out.subscribers_lost += before - subscribers.len();
                if subscribers.is_empty() {
                    out.without_subscriber += 1;
                } else {
                    out.latencies_us
                        .push(received.elapsed().as_secs_f64() * 1e6);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    for s in &subscribers {
        s.shutdown(std::net::Shutdown::Both).ok();
    }
    out
}

/// Connects to `addr`, retrying for `secs` while the other side starts.
fn connect(addr: &str, secs: f64) -> Result<TcpStream> {
    let start = Instant::now();
    loop {
        match TcpStream::connect(addr) {
            Ok(s) => return Ok(s),
            Err(e) if start.elapsed().as_secs_f64() < secs => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(e).with_context(|| format!("connecting to {addr}")),
        }
    }
}

/// Where `live-send` writes.
enum Out {
    Tcp(std::io::BufWriter<TcpStream>),
    Udp(UdpSocket),
}

/// Runs `live-send`: replays a take's frames at a rate; prints what it sent (JSON).
pub fn send(args: &LiveSendArgs) -> Result<()> {
    let what = args.take.display().to_string();
    let file = std::fs::File::open(&args.take).with_context(|| format!("opening {what}"))?;
    let mut reader = crate::io::centroids::CentroidReader::new(BufReader::new(file), &what)?;
    let info = reader.info().clone();
    let rate = args.rate.unwrap_or(info.rate_hz);
    if !(rate.is_finite() && rate >= 0.0) {
        bail!("--rate must be ≥ 0 frames per second, got {rate}");
    }
    let header = wire::encode_header(&info)?;
    let mut out = if args.udp {
        let s = UdpSocket::bind("0.0.0.0:0").context("opening a UDP socket")?;
        s.connect(&args.to)
            .with_context(|| format!("UDP --to {}", args.to))?;
        Out::Udp(s)
    } else {
        let s = connect(&args.to, args.connect_secs)?;
        s.set_nodelay(true).ok();
        Out::Tcp(std::io::BufWriter::new(s))
    };
    let put = |bytes: &[u8], out: &mut Out| -> Result<()> {
        match out {
            Out::Tcp(w) => wire::send(w, bytes).context("sending to live")?,
            Out::Udp(s) => {
                if bytes.len() > wire::MAX_DATAGRAM_BYTES {
                    bail!("a frame of {} bytes does not fit a datagram", bytes.len());
                }
                s.send(bytes).context("sending a datagram")?;
            }
        }
        Ok(())
    };
    put(&header, &mut out)?;
    let start = Instant::now();
    let mut sent = 0usize;
    let mut late_max_us = 0.0_f64;
    let most = args.frames.unwrap_or(usize::MAX);
    while sent < most {
        let Some(frame) = reader.next_frame()? else {
            break;
        };
        if rate > 0.0 {
            let due = Duration::from_secs_f64(sent as f64 / rate);
            let now = start.elapsed();
            match due.checked_sub(now) {
                Some(wait) if !wait.is_zero() => std::thread::sleep(wait),
                _ => {
                    let late = now.saturating_sub(due);
                    late_max_us = late_max_us.max(late.as_secs_f64() * 1e6);
                }
            }
        }
        put(&wire::encode_frame(&frame, info.cameras.len()), &mut out)?;
        sent += 1;
    }
    put(&wire::encode_end(), &mut out)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({
            "frames_sent": sent,
            "secs": secs,
            "rate_hz": rate,
            "late_max_us": late_max_us,
        })
    );
    Ok(())
}

/// Runs `live-subscribe`: reads what `live` publishes until it closes; checks that frames
/// come in order; prints the counts (JSON).
pub fn subscribe(args: &LiveSubscribeArgs) -> Result<()> {
    let stream = connect(&args.from, args.connect_secs)?;
    if args.stall_secs > 0.0 {
        std::thread::sleep(Duration::from_secs_f64(args.stall_secs));
    }
    let mut lines = Vec::new();
    let (mut frames, mut out_of_order, mut markers) = (0usize, 0usize, 0usize);
    let (mut first, mut last): (Option<u64>, Option<u64>) = (None, None);
    let mut header = serde_json::Value::Null;
    for (k, line) in BufReader::new(stream).lines().enumerate() {
        let line = line.with_context(|| format!("reading from {}", args.from))?;
        let v: serde_json::Value = serde_json::from_str(&line)
            .with_context(|| format!("{} line {}: not JSON", args.from, k + 1))?;
        if k == 0 {
            header = v;
        } else {
            let Some(f) = v["frame"].as_u64() else {
                bail!("{} line {}: no frame number", args.from, k + 1);
            };
            if last.is_some_and(|l| f <= l) {
                out_of_order += 1;
            }
            first.get_or_insert(f);
            last = Some(f);
            frames += 1;
            markers += v["markers"].as_object().map_or(0, serde_json::Map::len);
        }
        if args.out.is_some() {
            lines.push(line);
        }
    }
    if let Some(path) = &args.out {
        io::write_text_atomic(path, &(lines.join("\n") + "\n"))?;
    }
    println!(
        "{}",
        serde_json::json!({
            "schema": header["schema"],
            "frames": frames,
            "first_frame": first,
            "last_frame": last,
            "out_of_order": out_of_order,
            "markers_per_frame": if frames > 0 { markers as f64 / frames as f64 } else { 0.0 },
        })
    );
    Ok(())
}
