//! An OpenAI-compatible Chat Completions client: request bodies, bounded retries with
//! backoff that honour `retry-after`, and answers checked for refusals and truncation.
//!
//! The API key is read from the environment variable the config names and lives only in
//! an [`ApiKey`], whose `Debug` prints nothing of it; request bodies (what the cache
//! stores) never contain it.

use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::{json, Value};

use crate::config::{ImageDetail, VlmSettings};

/// Why a request produced no answer.
#[derive(Debug, thiserror::Error)]
pub enum VlmError {
    /// 400, 401, 403, 404, ...: retrying cannot help.
    #[error("{url}: HTTP {status}: {message}")]
    Refused {
        url: String,
        status: u16,
        message: String,
    },
    /// 429 with `insufficient_quota`: the account is out of credit.
    #[error("{url}: HTTP 429 insufficient_quota: {message}")]
    QuotaExceeded { url: String, message: String },
    #[error("{url}: no answer after {attempts} attempt(s): {last}")]
    RetriesExhausted {
        url: String,
        attempts: u32,
        last: String,
    },
    #[error("{url}: answer is not a Chat Completions response: {message}")]
    BadResponse { url: String, message: String },
    #[error("cannot build the HTTP client: {0}")]
    Client(String),
}

/// The API key; never printed.
#[derive(Clone)]
pub struct ApiKey(String);

impl std::fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

impl ApiKey {
    /// From the named environment variable; unset or empty = none.
    pub fn from_env(var: &str) -> Option<Self> {
        std::env::var(var)
            .ok()
            .map(|v| v.trim().to_string())
            .filter(|v| !v.is_empty())
            .map(ApiKey)
    }
}

/// One part of a user message.
#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    Text(String),
    /// PNG bytes, sent as a base64 data URL.
    Png(Vec<u8>),
}

/// A chat message: role plus parts.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub role: &'static str,
    pub parts: Vec<Part>,
}

impl Message {
    pub fn user(parts: Vec<Part>) -> Self {
        Self {
            role: "user",
            parts,
        }
    }

    pub fn assistant(text: &str) -> Self {
        Self {
            role: "assistant",
            parts: vec![Part::Text(text.into())],
        }
    }
}

/// The request body for `messages`, with the answer's JSON schema (`name`, schema) when
/// the config sends `response_format`. Deterministic: the same inputs give the same
/// bytes, which is what the record/replay cache keys on.
pub fn request_body(
    settings: &VlmSettings,
    messages: &[Message],
    schema: Option<(&str, &Value)>,
) -> Value {
    let detail = match settings.image_detail {
        ImageDetail::Low => "low",
        ImageDetail::High => "high",
        ImageDetail::Auto => "auto",
    };
    let messages: Vec<Value> = messages
        .iter()
        .map(|m| {
            let content: Vec<Value> = m
                .parts
                .iter()
                .map(|p| match p {
                    Part::Text(t) => json!({"type": "text", "text": t}),
                    Part::Png(bytes) => json!({
                        "type": "image_url",
                        "image_url": {
                            "url": format!(
                                "data:image/png;base64,{}",
                                base64::engine::general_purpose::STANDARD.encode(bytes)
                            ),
                            "detail": detail,
                        }
                    }),
                })
                .collect();
            // Assistant turns as plain strings: every server accepts that form.
            if m.role == "assistant" {
                let text = m
                    .parts
                    .iter()
                    .filter_map(|p| match p {
                        Part::Text(t) => Some(t.as_str()),
                        Part::Png(_) => None,
                    })
                    .collect::<Vec<_>>()
                    .join("\n");
                json!({"role": m.role, "content": text})
            } else {
                json!({"role": m.role, "content": content})
            }
        })
        .collect();
    let mut body = json!({
        "model": settings.model,
        "messages": messages,
        "temperature": settings.temperature,
        "max_tokens": settings.max_tokens,
    });
    // Only when asked for: some servers (Ollama) reject or ignore n.
    if settings.n > 1 {
        body["n"] = json!(settings.n);
    }
    if let (true, Some((name, schema))) = (settings.response_format, schema) {
        body["response_format"] = json!({
            "type": "json_schema",
            "json_schema": {"name": name, "strict": true, "schema": schema},
        });
    }
    body
}

/// What one choice of an answer holds.
#[derive(Debug, Clone, PartialEq)]
pub enum Choice {
    Content(String),
    /// The model declined (`message.refusal`).
    Refusal(String),
    /// Cut off by `max_tokens` (`finish_reason: length`); the JSON is incomplete.
    Truncated(String),
}

/// Token counts as the server reports them (0 when it does not).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Usage {
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub total_tokens: u64,
}

/// A parsed response.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    pub choices: Vec<Choice>,
    pub usage: Usage,
}

/// Parses a Chat Completions response body.
pub fn parse_response(body: &Value) -> Result<Answer, String> {
    let choices = body
        .get("choices")
        .and_then(Value::as_array)
        .ok_or("no 'choices' array")?;
    if choices.is_empty() {
        return Err("'choices' is empty".into());
    }
    let mut out = Vec::with_capacity(choices.len());
    for (n, c) in choices.iter().enumerate() {
        let message = c
            .get("message")
            .ok_or_else(|| format!("choice {n} has no 'message'"))?;
        let content = message.get("content").and_then(Value::as_str);
        let refusal = message.get("refusal").and_then(Value::as_str);
        let finish = c.get("finish_reason").and_then(Value::as_str);
        out.push(match (refusal, content, finish) {
            (Some(r), _, _) => Choice::Refusal(r.into()),
            (None, c, Some("length")) => Choice::Truncated(c.unwrap_or_default().into()),
            (None, Some(c), _) => Choice::Content(c.into()),
            (None, None, _) => return Err(format!("choice {n} has neither content nor refusal")),
        });
    }
    let count = |k: &str| {
        body.pointer(&format!("/usage/{k}"))
            .and_then(Value::as_u64)
            .unwrap_or(0)
    };
    Ok(Answer {
        choices: out,
        usage: Usage {
            prompt_tokens: count("prompt_tokens"),
            completion_tokens: count("completion_tokens"),
            total_tokens: count("total_tokens"),
        },
    })
}

/// A raw response and how it was obtained.
#[derive(Debug, Clone)]
pub struct Exchange {
    pub response: Value,
    pub attempts: u32,
    pub latency: Duration,
}

/// The HTTP client for one server.
#[derive(Debug, Clone)]
pub struct ChatClient {
    http: reqwest::Client,
    settings: VlmSettings,
    api_key: Option<ApiKey>,
    url: String,
}

/// What to do after a failed attempt.
enum Failure {
    /// Retry, after the server's wish if it said one.
    Retry {
        reason: String,
        after: Option<Duration>,
    },
    Fatal(VlmError),
}

impl ChatClient {
    /// A client for `settings`, the key read from `settings.api_key_env`.
    pub fn new(settings: &VlmSettings) -> Result<Self, VlmError> {
        Self::with_key(settings, ApiKey::from_env(&settings.api_key_env))
    }

    pub fn with_key(settings: &VlmSettings, api_key: Option<ApiKey>) -> Result<Self, VlmError> {
        let http = reqwest::Client::builder()
            .timeout(settings.timeout())
            .connect_timeout(settings.timeout().min(Duration::from_secs(10)))
            .build()
            .map_err(|e| VlmError::Client(e.to_string()))?;
        Ok(Self {
            http,
            url: format!(
                "{}/chat/completions",
                settings.base_url.trim_end_matches('/')
            ),
            settings: settings.clone(),
            api_key,
        })
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// Sends `body`, retrying what can be retried, and returns the response body.
    pub async fn send(&self, body: &Value) -> Result<Exchange, VlmError> {
        let start = Instant::now();
        let attempts = self.settings.max_retries + 1;
        let mut last = String::new();
        for attempt in 0..attempts {
            match self.attempt(body).await {
                Ok(response) => {
                    return Ok(Exchange {
                        response,
                        attempts: attempt + 1,
                        latency: start.elapsed(),
                    })
                }
                Err(Failure::Fatal(e)) => return Err(e),
                Err(Failure::Retry { reason, after }) => {
                    last = reason;
                    if attempt + 1 == attempts {
                        break;
                    }
                    let wait = match after {
                        Some(after) if after.as_secs_f64() > self.settings.retry_after_max_s => {
                            return Err(VlmError::RetriesExhausted {
                                url: self.url.clone(),
                                attempts: attempt + 1,
                                last: format!(
                                    "{last}; the server asks to wait {:.1} s, more than vlm.retry_after_max_s",
                                    after.as_secs_f64()
                                ),
                            })
                        }
                        Some(after) => after,
                        None => backoff(&self.settings, attempt),
                    };
                    tracing::warn!(
                        "VLM request to {} failed ({last}); retry {}/{} in {:.2} s",
                        self.url,
                        attempt + 1,
                        self.settings.max_retries,
                        wait.as_secs_f64()
                    );
                    tokio::time::sleep(wait).await;
                }
            }
        }
        Err(VlmError::RetriesExhausted {
            url: self.url.clone(),
            attempts,
            last,
        })
    }

    /// The response body, refused past [`MAX_RESPONSE_BYTES`] (a chat completion is a few
    /// kB; a server that streams without end must not take the robot PC's memory).
    async fn read_capped(&self, mut response: reqwest::Response) -> Result<String, Failure> {
        let too_large = |got: u64| {
            Failure::Fatal(VlmError::BadResponse {
                url: self.url.clone(),
                message: format!(
                    "the response is larger than {} MiB ({got} bytes or more)",
                    MAX_RESPONSE_BYTES >> 20
                ),
            })
        };
        if let Some(len) = response
            .content_length()
            .filter(|l| *l > MAX_RESPONSE_BYTES)
        {
            return Err(too_large(len));
        }
        let mut body = Vec::new();
        while let Some(chunk) = response.chunk().await.map_err(|e| Failure::Retry {
            reason: transport_reason(&e),
            after: None,
        })? {
            body.extend_from_slice(&chunk);
            if body.len() as u64 > MAX_RESPONSE_BYTES {
                return Err(too_large(body.len() as u64));
            }
        }
        Ok(String::from_utf8_lossy(&body).into_owned())
    }

    async fn attempt(&self, body: &Value) -> Result<Value, Failure> {
        let mut request = self.http.post(&self.url).json(body);
        if let Some(key) = &self.api_key {
            request = request.bearer_auth(&key.0);
        }
        let response = request.send().await.map_err(|e| Failure::Retry {
            reason: transport_reason(&e),
            after: None,
        })?;
        let status = response.status().as_u16();
        let after = retry_after(response.headers());
        let text = self.read_capped(response).await?;
        if (200..300).contains(&status) {
            return serde_json::from_str(&text).map_err(|e| {
                Failure::Fatal(VlmError::BadResponse {
                    url: self.url.clone(),
                    message: format!("{e}: {}", truncate(&text, 200)),
                })
            });
        }
        let message = error_message(&text);
        if status == 429 && text.contains("insufficient_quota") {
            return Err(Failure::Fatal(VlmError::QuotaExceeded {
                url: self.url.clone(),
                message,
            }));
        }
        if status == 408 || status == 409 || status == 429 || status >= 500 {
            return Err(Failure::Retry {
                reason: format!("HTTP {status}: {message}"),
                after,
            });
        }
        Err(Failure::Fatal(VlmError::Refused {
            url: self.url.clone(),
            status,
            message,
        }))
    }
}

fn transport_reason(e: &reqwest::Error) -> String {
    if e.is_timeout() {
        "timed out".into()
    } else if e.is_connect() {
        "cannot connect".into()
    } else {
        // The error's own text names the URL, never the headers (the key).
        e.to_string()
    }
}

/// initial * 2^attempt, at most max, times a random factor in [0.5, 1] so clients that
/// failed together do not retry together.
fn backoff(s: &VlmSettings, attempt: u32) -> Duration {
    let base = (s.backoff_initial_s * 2f64.powi(attempt as i32)).min(s.backoff_max_s);
    Duration::from_secs_f64(base * (0.5 + 0.5 * fastrand::f64()))
}

/// `retry-after-ms`, `retry-after` (seconds) or `x-ratelimit-reset-requests` /
/// `-tokens` (`1s`, `250ms`, `6m0s`), the longest the server named.
fn retry_after(headers: &reqwest::header::HeaderMap) -> Option<Duration> {
    let get = |k: &str| headers.get(k).and_then(|v| v.to_str().ok());
    if let Some(ms) = get("retry-after-ms").and_then(|v| v.trim().parse::<f64>().ok()) {
        return Some(Duration::from_secs_f64(ms.max(0.0) / 1e3));
    }
    if let Some(s) = get("retry-after").and_then(|v| v.trim().parse::<f64>().ok()) {
        return Some(Duration::from_secs_f64(s.max(0.0)));
    }
    ["x-ratelimit-reset-requests", "x-ratelimit-reset-tokens"]
        .iter()
        .filter_map(|k| get(k).and_then(parse_go_duration))
        .max()
}

/// `1s`, `250ms`, `6m0s`, `1h2m3.5s`.
fn parse_go_duration(text: &str) -> Option<Duration> {
    let mut total = 0.0;
    let mut number = String::new();
    let mut chars = text.trim().chars().peekable();
    let mut any = false;
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() || c == '.' {
            number.push(c);
            continue;
        }
        let value: f64 = number.parse().ok()?;
        number.clear();
        let unit = match c {
            'h' => 3600.0,
            'm' if chars.peek() == Some(&'s') => {
                chars.next();
                1e-3
            }
            'm' => 60.0,
            's' => 1.0,
            _ => return None,
        };
        total += value * unit;
        any = true;
    }
    (any && number.is_empty()).then(|| Duration::from_secs_f64(total))
}

fn error_message(text: &str) -> String {
    serde_json::from_str::<Value>(text)
        .ok()
        .and_then(|v| {
            v.pointer("/error/message")
                .and_then(Value::as_str)
                .map(String::from)
        })
        .unwrap_or_else(|| truncate(text, 200))
}

/// The largest response body read [bytes].
pub const MAX_RESPONSE_BYTES: u64 = 8 << 20;

fn truncate(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((i, _)) => format!("{}...", &text[..i]),
        None => text.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_answers_parse() {
        assert_eq!(parse_go_duration("1s"), Some(Duration::from_secs(1)));
        assert_eq!(parse_go_duration("250ms"), Some(Duration::from_millis(250)));
        assert_eq!(parse_go_duration("6m0s"), Some(Duration::from_secs(360)));
        assert_eq!(parse_go_duration("soon"), None);
        assert_eq!(parse_go_duration("5"), None);
        let a = parse_response(&json!({
            "choices": [
                {"message": {"content": "{}"}, "finish_reason": "stop"},
                {"message": {"content": null, "refusal": "no"}, "finish_reason": "stop"},
                {"message": {"content": "{\"reas"}, "finish_reason": "length"},
            ],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15}
        }))
        .unwrap();
        assert_eq!(
            a.choices,
            [
                Choice::Content("{}".into()),
                Choice::Refusal("no".into()),
                Choice::Truncated("{\"reas".into())
            ]
        );
        assert_eq!(a.usage.total_tokens, 15);
        assert!(parse_response(&json!({"choices": []})).is_err());
        assert!(parse_response(&json!({"error": "x"})).is_err());
    }

    #[test]
    fn the_key_is_never_printed() {
        let key = ApiKey("sk-secret-123".into());
        assert!(!format!("{key:?}").contains("secret"));
        let s = crate::config::PlannerConfig::embedded().vlm;
        let client = ChatClient::with_key(&s, Some(key)).unwrap();
        assert!(!format!("{client:?}").contains("secret"));
    }

    #[test]
    fn bodies_follow_the_config() {
        let mut s = crate::config::PlannerConfig::embedded().vlm;
        let schema = json!({"type": "object"});
        let msgs = [Message::user(vec![
            Part::Text("hi".into()),
            Part::Png(vec![1, 2, 3]),
        ])];
        let b = request_body(&s, &msgs, Some(("plan", &schema)));
        assert_eq!(b["response_format"]["json_schema"]["name"], "plan");
        assert_eq!(b.get("n"), None, "n = 1 is not sent");
        let url = b["messages"][0]["content"][1]["image_url"]["url"]
            .as_str()
            .unwrap();
        assert_eq!(url, "data:image/png;base64,AQID");
        assert_eq!(
            b["messages"][0]["content"][1]["image_url"]["detail"],
            "high"
        );
        s.response_format = false;
        s.n = 3;
        let b = request_body(&s, &msgs, Some(("plan", &schema)));
        assert_eq!(b.get("response_format"), None);
        assert_eq!(b["n"], 3);
        assert_eq!(b, request_body(&s, &msgs, Some(("plan", &schema))));
    }
}
