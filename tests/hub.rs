//! `from_pretrained("owner/repo")` against a local stand-in for the HuggingFace
//! hub: a server on 127.0.0.1 that answers `/{repo}/resolve/main/{file}` the way
//! the hub does (ETag, X-Repo-Commit, ranged 206 answers), `HF_ENDPOINT` pointing
//! at it and a fresh `HF_HOME`. One test, run in order, because the variables
//! are the process's own. Built only with `--features hub` (`.ci/run` does so).

mod common;

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use common::fixture_path;
use mcstereo::candle::Device;
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::testing::TempDir;
use mcstereo::{Config, MCStereo};

const REPO: &str = "mcstereo-test/random-weights";
const COMMIT: &str = "0123456789abcdef0123456789abcdef01234567";

/// The files of one repo, served until `stop`.
struct Hub {
    addr: String,
    requests: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Hub {
    fn serve(files: HashMap<String, Vec<u8>>) -> Hub {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let (requests, stop) = (
            Arc::new(AtomicUsize::new(0)),
            Arc::new(AtomicBool::new(false)),
        );
        let (count, done) = (requests.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if done.load(Ordering::SeqCst) {
                    break;
                }
                count.fetch_add(1, Ordering::SeqCst);
                answer(stream.unwrap(), &files);
            }
        });
        Hub {
            addr,
            requests,
            stop,
            thread: Some(thread),
        }
    }

    /// Stops accepting: later connections are refused.
    fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(&self.addr); // wakes the accept loop
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

/// One HTTP/1.1 exchange: `GET /{repo}/resolve/main/{file}` with an optional
/// `Range: bytes=a-[b]`, answered 206 with the hub's headers, or 404.
fn answer(stream: TcpStream, files: &HashMap<String, Vec<u8>>) {
    let mut reader = BufReader::new(stream.try_clone().unwrap());
    let mut request = String::new();
    reader.read_line(&mut request).unwrap();
    let mut range = None;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap() == 0 || line == "\r\n" {
            break;
        }
        if let Some((name, value)) = line.trim_end().split_once(':') {
            if name.eq_ignore_ascii_case("range") {
                range = value.trim().strip_prefix("bytes=").map(str::to_owned);
            }
        }
    }
    let path = request.split_whitespace().nth(1).unwrap_or("");
    let prefix = format!("/{REPO}/resolve/main/");
    let body = path.strip_prefix(&prefix).and_then(|name| files.get(name));
    let mut out = stream;
    let Some(body) = body else {
        let _ = out
            .write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
        return;
    };
    let (start, end) = match range.as_deref().and_then(|r| r.split_once('-')) {
        Some((a, b)) => (
            a.parse().unwrap_or(0),
            b.parse().unwrap_or(body.len() - 1).min(body.len() - 1),
        ),
        None => (0, body.len() - 1),
    };
    let head = format!(
        "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {start}-{end}/{}\r\nETag: \"{:08x}-{}\"\r\nX-Repo-Commit: {COMMIT}\r\nConnection: close\r\n\r\n",
        end + 1 - start,
        body.len(),
        mcstereo::testing::crc32(body),
        body.len()
    );
    let _ = out.write_all(head.as_bytes());
    let _ = out.write_all(&body[start..=end]);
}

/// config.json and model.safetensors as `mcstereo convert` writes them.
fn converted_files(dir: &Path) -> HashMap<String, Vec<u8>> {
    let checkpoint = fixture_path("case-a", "checkpoint.pth");
    mcstereo::checkpoint::convert::convert(&checkpoint, dir, &Config::default()).unwrap();
    [CONFIG_FILE, WEIGHTS_FILE]
        .map(|f| (f.to_owned(), std::fs::read(dir.join(f)).unwrap()))
        .into_iter()
        .collect()
}

fn scratch(tag: &str) -> TempDir {
    TempDir::new_in(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        &format!("hub-{tag}"),
    )
}

/// The model's fnet output on a small image, to tell two loads apart.
fn fingerprint(model: &MCStereo) -> Vec<f32> {
    let image =
        mcstereo::candle::Tensor::ones((1, 3, 32, 32), mcstereo::candle::DType::F32, &Device::Cpu)
            .unwrap()
            .affine(100.0, 0.0)
            .unwrap();
    model
        .features(&image)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn hub_download_then_cache_then_offline() {
    let files = converted_files(&scratch("repo"));
    let mut hub = Hub::serve(files.clone());
    let home = scratch("home");
    std::env::set_var("HF_ENDPOINT", format!("http://{}", hub.addr));
    std::env::set_var("HF_HOME", home.path());
    std::env::remove_var("HF_HUB_OFFLINE");

    let downloaded = MCStereo::from_pretrained(REPO, &Device::Cpu)
        .unwrap_or_else(|e| panic!("download from the local hub: {e}"));
    let served = hub.requests.load(Ordering::SeqCst);
    assert!(
        served >= 2,
        "both files must come from the server ({served} requests)"
    );
    hub.stop();

    // Same bytes as the files served, now in HF_HOME's cache layout.
    let snapshot = home.join(format!(
        "hub/models--{}/snapshots/{COMMIT}",
        REPO.replace('/', "--")
    ));
    for (name, bytes) in &files {
        assert_eq!(
            &std::fs::read(snapshot.join(name)).unwrap(),
            bytes,
            "{name}"
        );
    }
    let cached = MCStereo::from_pretrained(REPO, &Device::Cpu)
        .unwrap_or_else(|e| panic!("with the server stopped, the cache must serve: {e}"));
    assert_eq!(fingerprint(&cached), fingerprint(&downloaded));

    let empty_home = scratch("empty-home");
    std::env::set_var("HF_HOME", empty_home.path());
    std::env::set_var("HF_HUB_OFFLINE", "1");
    let e = MCStereo::from_pretrained(REPO, &Device::Cpu).expect_err("empty cache, offline");
    let message = e.to_string();
    assert!(
        message.contains(REPO)
            && message.contains("HF_HUB_OFFLINE=1")
            && message.contains("not in the HF cache"),
        "{message}"
    );
}
