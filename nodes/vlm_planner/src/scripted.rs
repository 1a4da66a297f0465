//! A local HTTP server that speaks the Chat Completions protocol from a script: what the
//! tests (and the DDS system test) put in place of a VLM. Plain `std::net`, one thread
//! per connection, one request per connection (`Connection: close`).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::{json, Value};

/// What the server does with one request.
#[derive(Debug, Clone)]
pub enum Reply {
    /// A status, extra headers and a body.
    Http {
        status: u16,
        headers: Vec<(String, String)>,
        body: String,
    },
    /// Waits this long, then replies.
    Slow(Duration, Box<Reply>),
    /// Accepts the request and never answers (until the server stops).
    Hang,
    /// 200 with no length, then bytes without end (until the client hangs up).
    Endless,
}

impl Reply {
    /// 200 with a completion whose choices hold these contents.
    pub fn contents<S: AsRef<str>>(contents: &[S]) -> Reply {
        Reply::ok(completion(contents, "stop"))
    }

    pub fn content(content: &str) -> Reply {
        Self::contents(&[content])
    }

    pub fn ok(body: Value) -> Reply {
        Reply::Http {
            status: 200,
            headers: vec![],
            body: body.to_string(),
        }
    }

    /// An OpenAI-style error body.
    pub fn error(status: u16, code: &str, message: &str) -> Reply {
        Reply::Http {
            status,
            headers: vec![],
            body: json!({"error": {"message": message, "type": code, "code": code}}).to_string(),
        }
    }

    pub fn with_header(self, name: &str, value: &str) -> Reply {
        match self {
            Reply::Http {
                status,
                mut headers,
                body,
            } => {
                headers.push((name.into(), value.into()));
                Reply::Http {
                    status,
                    headers,
                    body,
                }
            }
            other => other,
        }
    }
}

/// A Chat Completions response body.
pub fn completion<S: AsRef<str>>(contents: &[S], finish_reason: &str) -> Value {
    let choices: Vec<Value> = contents
        .iter()
        .enumerate()
        .map(|(i, c)| {
            json!({
                "index": i,
                "message": {"role": "assistant", "content": c.as_ref(), "refusal": null},
                "finish_reason": finish_reason,
            })
        })
        .collect();
    json!({
        "id": "chatcmpl-scripted",
        "object": "chat.completion",
        "model": "scripted",
        "choices": choices,
        "usage": {"prompt_tokens": 1000, "completion_tokens": 100, "total_tokens": 1100},
    })
}

/// A request as the server saw it.
#[derive(Debug, Clone)]
pub struct Received {
    pub path: String,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    pub body: Value,
}

type Script = dyn Fn(usize, &Received) -> Reply + Send + Sync;

/// The running server; stops when dropped.
pub struct ScriptedServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    received: Arc<Mutex<Vec<Received>>>,
    accept: Option<JoinHandle<()>>,
}

impl ScriptedServer {
    /// Listens on 127.0.0.1 (a free port); `script(n, request)` answers the n-th request
    /// (0-based).
    pub fn start(
        script: impl Fn(usize, &Received) -> Reply + Send + Sync + 'static,
    ) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(Mutex::new(Vec::new()));
        let script: Arc<Script> = Arc::new(script);
        let (stop2, received2) = (stop.clone(), received.clone());
        let accept = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if stop2.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                let (script, received, stop) = (script.clone(), received2.clone(), stop2.clone());
                std::thread::spawn(move || {
                    let _ = serve(stream, &*script, &received, &stop);
                });
            }
        });
        Ok(Self {
            addr,
            stop,
            received,
            accept: Some(accept),
        })
    }

    /// Always answers `reply`.
    pub fn always(reply: Reply) -> std::io::Result<Self> {
        Self::start(move |_, _| reply.clone())
    }

    /// Answers the n-th request with `replies[n]`, the last one after that.
    pub fn sequence(replies: Vec<Reply>) -> std::io::Result<Self> {
        Self::start(move |n, _| replies[n.min(replies.len() - 1)].clone())
    }

    /// The base URL to configure (`http://127.0.0.1:PORT/v1`).
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// Every request received so far.
    pub fn received(&self) -> Vec<Received> {
        self.received.lock().map(|r| r.clone()).unwrap_or_default()
    }
}

impl Drop for ScriptedServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Wake the accept loop.
        let _ = TcpStream::connect(self.addr);
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn serve(
    mut stream: TcpStream,
    script: &Script,
    received: &Mutex<Vec<Received>>,
    stop: &AtomicBool,
) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 16384];
    let header_end = loop {
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break p;
        }
    };
    let head = String::from_utf8_lossy(&buf[..header_end]).to_string();
    let mut lines = head.split("\r\n");
    let path = lines
        .next()
        .and_then(|l| l.split_whitespace().nth(1))
        .unwrap_or("/")
        .to_string();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let length: usize = headers
        .iter()
        .find(|(k, _)| k == "content-length")
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0);
    let mut body = buf[header_end + 4..].to_vec();
    while body.len() < length {
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            break;
        }
        body.extend_from_slice(&chunk[..n]);
    }
    let request = Received {
        path,
        headers,
        body: serde_json::from_slice(&body).unwrap_or(Value::Null),
    };
    let n = {
        let mut r = received
            .lock()
            .map_err(|_| std::io::Error::other("poisoned"))?;
        r.push(request.clone());
        r.len() - 1
    };
    let mut reply = script(n, &request);
    loop {
        match reply {
            Reply::Slow(wait, next) => {
                sleep_unless_stopped(wait, stop);
                reply = *next;
            }
            Reply::Hang => {
                sleep_unless_stopped(Duration::from_secs(3600), stop);
                return Ok(());
            }
            Reply::Endless => {
                stream.write_all(
                    b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\nconnection: close\r\n\r\n{\"choices\": \"",
                )?;
                let block = vec![b'a'; 64 * 1024];
                while !stop.load(Ordering::SeqCst) {
                    // Fails once the client has closed the connection.
                    stream.write_all(&block)?;
                }
                return Ok(());
            }
            Reply::Http {
                status,
                headers,
                body,
            } => {
                let mut out = format!(
                    "HTTP/1.1 {status} {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n",
                    if status < 400 { "OK" } else { "Error" },
                    body.len()
                );
                for (k, v) in headers {
                    out.push_str(&format!("{k}: {v}\r\n"));
                }
                out.push_str("\r\n");
                out.push_str(&body);
                stream.write_all(out.as_bytes())?;
                return stream.flush();
            }
        }
    }
}

fn sleep_unless_stopped(total: Duration, stop: &AtomicBool) {
    let end = std::time::Instant::now() + total;
    while std::time::Instant::now() < end && !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The text parts of a request's messages, joined.
pub fn request_text(r: &Received) -> String {
    let mut out = String::new();
    for m in r.body["messages"].as_array().into_iter().flatten() {
        match &m["content"] {
            Value::String(s) => out.push_str(s),
            Value::Array(parts) => {
                for p in parts {
                    if let Some(t) = p["text"].as_str() {
                        out.push_str(t);
                        out.push('\n');
                    }
                }
            }
            _ => {}
        }
    }
    out
}

/// A stand-in VLM for the shipped prompts that answers like a careful model: two
/// sub-tasks (grasp, place) for any instruction, and for a trajectory request a path
/// that starts at the gripper's voxel named in the prompt and walks one cell or level
/// at a time to a goal (c3 at level 0 to grasp, d4 at level 1 to place).
pub fn planner_script(_n: usize, r: &Received) -> Reply {
    let text = request_text(r);
    if text.contains("task planner") {
        return Reply::content(
            &json!({
                "reasoning": "One object to move: grasp it, then release it at the goal.",
                "subtasks": [
                    {"description": "grasp the red block", "ends_with_gripper": "close"},
                    {"description": "place the red block on the target", "ends_with_gripper": "open"},
                ],
            })
            .to_string(),
        );
    }
    let start = text
        .split("The gripper is now in cell ")
        .nth(1)
        .and_then(|rest| {
            let (id, rest) = rest.split_once(" at level ")?;
            let level: i64 = rest
                .chars()
                .take_while(char::is_ascii_digit)
                .collect::<String>()
                .parse()
                .ok()?;
            let mut chars = id.chars();
            let col = i64::from(chars.next()? as u8) - i64::from(b'a');
            let row: i64 = chars.as_str().parse().ok()?;
            Some((col, row, level))
        });
    let Some(mut at) = start else {
        return Reply::content("I cannot tell where the gripper is.");
    };
    let goal = if text.contains("gripper closes") {
        (2, 3, 0)
    } else {
        (3, 4, 1)
    };
    let mut waypoints = vec![at];
    while at != goal {
        let step = |a: i64, b: i64| a + (b - a).signum();
        at = (step(at.0, goal.0), step(at.1, goal.1), step(at.2, goal.2));
        waypoints.push(at);
    }
    let waypoints: Vec<Value> = waypoints
        .iter()
        .map(|(c, r, l)| {
            json!({"cell": format!("{}{}", char::from(b'a' + *c as u8), r), "level": l})
        })
        .collect();
    Reply::content(
        &json!({"reasoning": "Straight to the goal, one voxel at a time.", "waypoints": waypoints})
            .to_string(),
    )
}
