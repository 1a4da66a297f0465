//! The Chat Completions client against a local scripted server: retries, backoff,
//! retry-after, errors that must not be retried, timeouts, and the key.

use std::time::{Duration, Instant};

use serde_json::json;
use vlm_planner::client::{parse_response, ApiKey, ChatClient, Choice, VlmError};
use vlm_planner::config::{PlannerConfig, VlmSettings};
use vlm_planner::scripted::{Reply, ScriptedServer};

fn settings(server: &ScriptedServer) -> VlmSettings {
    let mut s = PlannerConfig::embedded().vlm;
    s.base_url = server.base_url();
    s.timeout_s = 0.5;
    s.backoff_initial_s = 0.01;
    s.backoff_max_s = 0.02;
    s.max_retries = 2;
    s
}

fn body() -> serde_json::Value {
    json!({"model": "m", "messages": [{"role": "user", "content": "hi"}]})
}

async fn send(server: &ScriptedServer, key: Option<&str>) -> Result<(String, u32), VlmError> {
    let client = ChatClient::with_key(&settings(server), key.map(test_key)).unwrap();
    let ex = client.send(&body()).await?;
    let answer = parse_response(&ex.response).unwrap();
    match &answer.choices[0] {
        Choice::Content(c) => Ok((c.clone(), ex.attempts)),
        other => panic!("{other:?}"),
    }
}

fn test_key(k: &str) -> ApiKey {
    // The only way in is the environment, as in production.
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let var = format!("TDP_TEST_KEY_{}_{n}", std::process::id());
    std::env::set_var(&var, k);
    let key = ApiKey::from_env(&var).unwrap();
    std::env::remove_var(&var);
    key
}

#[tokio::test]
async fn a_good_answer_arrives_with_the_key_as_bearer() {
    let server = ScriptedServer::always(Reply::content("hello")).unwrap();
    assert_eq!(
        send(&server, Some("sk-1")).await.unwrap(),
        ("hello".into(), 1)
    );
    let r = &server.received()[0];
    assert_eq!(r.path, "/v1/chat/completions");
    assert!(r
        .headers
        .iter()
        .any(|(k, v)| k == "authorization" && v == "Bearer sk-1"));
    send(&server, None).await.unwrap();
    assert!(!server.received()[1]
        .headers
        .iter()
        .any(|(k, _)| k == "authorization"));
}

#[tokio::test]
async fn rate_limits_are_retried_after_what_the_server_asks() {
    let server = ScriptedServer::sequence(vec![
        Reply::error(429, "rate_limit_exceeded", "slow down").with_header("retry-after", "0.3"),
        Reply::content("ok"),
    ])
    .unwrap();
    let t = Instant::now();
    assert_eq!(send(&server, None).await.unwrap(), ("ok".into(), 2));
    // The backoff alone would be <= 20 ms; the server asked for 300 ms.
    assert!(
        t.elapsed() >= Duration::from_millis(300),
        "{:?}",
        t.elapsed()
    );
}

#[tokio::test]
async fn a_retry_after_beyond_the_limit_fails_at_once() {
    let server = ScriptedServer::always(
        Reply::error(429, "rate_limit_exceeded", "later").with_header("retry-after", "3600"),
    )
    .unwrap();
    let t = Instant::now();
    let err = send(&server, None).await.unwrap_err().to_string();
    assert!(err.contains("retry_after_max_s"), "{err}");
    assert!(t.elapsed() < Duration::from_secs(1));
    assert_eq!(server.received().len(), 1);
}

#[tokio::test]
async fn server_errors_are_retried_a_bounded_number_of_times() {
    let server = ScriptedServer::sequence(vec![
        Reply::error(500, "server_error", "oops"),
        Reply::error(503, "server_error", "busy"),
        Reply::content("third time"),
    ])
    .unwrap();
    assert_eq!(send(&server, None).await.unwrap(), ("third time".into(), 3));

    let server = ScriptedServer::always(Reply::error(500, "server_error", "down")).unwrap();
    match send(&server, None).await {
        Err(VlmError::RetriesExhausted { attempts, last, .. }) => {
            assert_eq!(attempts, 3);
            assert!(last.contains("500") && last.contains("down"), "{last}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(server.received().len(), 3, "1 attempt + max_retries 2");
}

#[tokio::test]
async fn unauthorised_bad_requests_and_empty_quota_are_not_retried() {
    let server = ScriptedServer::always(Reply::error(401, "invalid_api_key", "bad key")).unwrap();
    match send(&server, Some("sk-wrong-key")).await {
        Err(e @ VlmError::Refused { status: 401, .. }) => {
            assert!(!e.to_string().contains("sk-wrong-key"), "{e}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(server.received().len(), 1);

    let server = ScriptedServer::always(Reply::error(400, "invalid_request", "no")).unwrap();
    assert!(matches!(
        send(&server, None).await,
        Err(VlmError::Refused { status: 400, .. })
    ));
    assert_eq!(server.received().len(), 1);

    let server =
        ScriptedServer::always(Reply::error(429, "insufficient_quota", "out of credit")).unwrap();
    assert!(matches!(
        send(&server, None).await,
        Err(VlmError::QuotaExceeded { .. })
    ));
    assert_eq!(server.received().len(), 1);
}

#[tokio::test]
async fn a_hanging_server_times_out_after_the_retries() {
    let server = ScriptedServer::always(Reply::Hang).unwrap();
    let t = Instant::now();
    match send(&server, None).await {
        Err(VlmError::RetriesExhausted { attempts, last, .. }) => {
            assert_eq!(attempts, 3);
            assert!(last.contains("timed out"), "{last}");
        }
        other => panic!("{other:?}"),
    }
    // 3 attempts x 0.5 s + small backoffs.
    let e = t.elapsed();
    assert!(
        e >= Duration::from_millis(1500) && e < Duration::from_secs(3),
        "{e:?}"
    );
}

#[tokio::test]
async fn a_slow_answer_within_the_timeout_is_fine_and_beyond_it_is_retried() {
    let server = ScriptedServer::always(Reply::Slow(
        Duration::from_millis(200),
        Box::new(Reply::content("late")),
    ))
    .unwrap();
    assert_eq!(send(&server, None).await.unwrap(), ("late".into(), 1));
    let server = ScriptedServer::sequence(vec![
        Reply::Slow(
            Duration::from_millis(900),
            Box::new(Reply::content("too late")),
        ),
        Reply::content("in time"),
    ])
    .unwrap();
    assert_eq!(send(&server, None).await.unwrap(), ("in time".into(), 2));
}

#[tokio::test]
async fn a_body_that_is_not_json_is_a_bad_response() {
    let server = ScriptedServer::always(Reply::Http {
        status: 200,
        headers: vec![],
        body: "<html>proxy error</html>".into(),
    })
    .unwrap();
    assert!(matches!(
        send(&server, None).await,
        Err(VlmError::BadResponse { .. })
    ));
}

#[tokio::test]
async fn nothing_listening_is_a_connection_error_after_retries() {
    let server = ScriptedServer::always(Reply::content("x")).unwrap();
    let mut s = settings(&server);
    drop(server);
    s.base_url = "http://127.0.0.1:9/v1".into();
    let client = ChatClient::with_key(&s, None).unwrap();
    let err = client.send(&body()).await.unwrap_err().to_string();
    assert!(err.contains("3 attempt"), "{err}");
}

#[tokio::test]
async fn oversized_or_endless_answers_are_refused_not_buffered() {
    use vlm_planner::client::MAX_RESPONSE_BYTES;
    let big = "x".repeat(MAX_RESPONSE_BYTES as usize + 1);
    for reply in [
        Reply::Http {
            status: 200,
            headers: vec![],
            body: big,
        },
        Reply::Endless,
    ] {
        let server = ScriptedServer::always(reply).unwrap();
        let mut s = settings(&server);
        s.timeout_s = 20.0;
        let client = ChatClient::with_key(&s, None).unwrap();
        let t = Instant::now();
        let err = client.send(&body()).await.unwrap_err().to_string();
        assert!(err.contains("larger than 8 MiB"), "{err}");
        assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
        assert_eq!(server.received().len(), 1, "not retried");
    }
}

#[test]
fn the_key_goes_in_clear_text_only_to_this_machine_or_a_private_address() {
    use vlm_planner::config::check_base_url;
    for ok in [
        "https://api.openai.com/v1",
        "https://my-vllm.lab:8443/v1",
        "http://localhost:8000/v1",
        "http://127.0.0.1:9/v1",
        "http://10.1.2.3:8000/v1",
        "http://192.168.0.20/v1",
        "http://172.16.5.5/v1",
        "http://[::1]:8000/v1",
        "http://[fd12::1]/v1",
    ] {
        assert!(check_base_url(ok).is_ok(), "{ok}: {:?}", check_base_url(ok));
    }
    for bad in [
        "http://api.openai.com/v1",
        "http://my-vllm.lab/v1",
        "http://8.8.8.8/v1",
        "http://172.32.0.1/v1",
        "http://[2001:db8::1]/v1",
        "ftp://localhost/v1",
        "localhost:8000",
    ] {
        let err = check_base_url(bad).unwrap_err();
        assert!(err.contains(bad), "{bad}: {err}");
    }
    assert!(check_base_url("http://api.openai.com/v1")
        .unwrap_err()
        .contains("clear text"));
}
