//! How `status`, `restart` and `stop` reach a running `supervisor run`: a Unix socket at
//! `/tmp/dinobot-<namespace>.sock` carrying one JSON line each way.
//!
//! Why a socket and not an iceoryx2 request-response service: the replies are variable
//! length (a status table, error text) where iceoryx2 wants fixed-size `#[repr(C)]` payloads
//! that would have to be added to `shm_types` for a purely local control path; its server
//! side polls; and the socket still answers when shared memory is the thing that is wedged.
//! A socket also tells "no supervisor" apart from "busy" at once (connection refused), and
//! a stale file left by a SIGKILLed supervisor is detected and replaced the same way.
//! Keyed by namespace, so pipelines run side by side.

use crate::status::StatusReport;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

/// What a client asks.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case")]
pub enum Request {
    /// The status report.
    Status,
    /// Restart one process; the others keep running.
    Restart {
        /// Process name.
        name: String,
    },
    /// Halt the arm, stop every process, exit.
    Stop,
}

/// The supervisor's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reply", rename_all = "kebab-case")]
pub enum Response {
    /// Status report.
    Status(StatusReport),
    /// Done; the text says what happened.
    Done {
        /// Human-readable outcome.
        message: String,
    },
    /// Refused; the text says why.
    Error {
        /// Human-readable reason.
        message: String,
    },
}

/// A request from a client with the way back to it.
pub type Incoming = (Request, mpsc::Sender<Response>);

/// Why the endpoint could not be served or reached.
#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    /// Another supervisor answers on the socket.
    #[error(
        "a supervisor is already running in namespace `{namespace}` (socket {path}); stop it \
         with `supervisor stop` or pick another namespace"
    )]
    AlreadyRunning {
        /// Namespace.
        namespace: String,
        /// Socket path.
        path: PathBuf,
    },
    /// No supervisor listens.
    #[error("no supervisor is running in namespace `{namespace}` (no socket at {path})")]
    NotRunning {
        /// Namespace.
        namespace: String,
        /// Socket path.
        path: PathBuf,
    },
    /// Socket I/O failed.
    #[error("control socket {path}: {error}")]
    Io {
        /// Socket path.
        path: PathBuf,
        /// OS error.
        error: std::io::Error,
    },
    /// The other side spoke something else.
    #[error("control socket {path}: bad message: {message}")]
    Protocol {
        /// Socket path.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

/// Socket path of `namespace`.
pub fn socket_path(namespace: &str) -> PathBuf {
    PathBuf::from(format!("/tmp/dinobot-{namespace}.sock"))
}

/// The serving side; removes its socket file when dropped.
pub struct Endpoint {
    path: PathBuf,
    /// The serving thread; it ends after answering a stop request.
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Endpoint {
    /// Binds the socket of `namespace` and serves it on a thread, handing each request to
    /// `tx` and writing back whatever answer the supervisor sends.
    pub fn serve(namespace: &str, tx: mpsc::Sender<Incoming>) -> Result<Self, EndpointError> {
        let path = socket_path(namespace);
        let io = |error| EndpointError::Io {
            path: path.clone(),
            error,
        };
        if path.exists() {
            if UnixStream::connect(&path).is_ok() {
                return Err(EndpointError::AlreadyRunning {
                    namespace: namespace.to_string(),
                    path,
                });
            }
            // Nobody listens: a supervisor died without cleaning up.
            tracing::warn!(socket = %path.display(), "removing stale control socket");
            std::fs::remove_file(&path).map_err(io)?;
        }
        let listener = UnixListener::bind(&path).map_err(io)?;
        let thread = std::thread::Builder::new()
            .name("control-endpoint".into())
            .spawn(move || accept_loop(listener, tx))
            .map_err(io)?;
        Ok(Self {
            path,
            thread: Some(thread),
        })
    }

    /// Removes the socket, then sends the last reply (to `supervisor stop`) and waits until
    /// it is written, so that the client returns only when the supervisor is done.
    pub fn close(mut self, last: Option<(mpsc::Sender<Response>, Response)>) {
        let _ = std::fs::remove_file(&self.path);
        if let Some((back, response)) = last
            && back.send(response).is_ok()
        {
            // Only a stop request ends the thread; otherwise it is blocked in accept.
            let _ = self.thread.take().map(|t| t.join());
        }
    }
}

impl Drop for Endpoint {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn accept_loop(listener: UnixListener, tx: mpsc::Sender<Incoming>) {
    for stream in listener.incoming() {
        let Ok(stream) = stream else { continue };
        // Errors are per client; the loop ends with the process.
        let (request, written) = answer(stream, &tx);
        if let Err(e) = written {
            tracing::warn!("control request failed: {e}");
        }
        if request == Some(Request::Stop) {
            return;
        }
    }
}

/// Longest a client waits for the supervisor: a stop runs the full shutdown first.
const REPLY_TIMEOUT: Duration = Duration::from_secs(60);

/// Answers one client; returns its request, if it parsed, and whether the reply went out.
fn answer(
    stream: UnixStream,
    tx: &mpsc::Sender<Incoming>,
) -> (Option<Request>, std::io::Result<()>) {
    let mut line = String::new();
    let read = stream
        .set_read_timeout(Some(Duration::from_secs(2)))
        .and_then(|()| BufReader::new(&stream).read_line(&mut line));
    if let Err(e) = read {
        return (None, Err(e));
    }
    let request = serde_json::from_str::<Request>(&line);
    let response = match &request {
        Ok(req) => {
            let (back_tx, back_rx) = mpsc::channel();
            if tx.send((req.clone(), back_tx)).is_err() {
                return (None, Ok(()));
            }
            back_rx
                .recv_timeout(REPLY_TIMEOUT)
                .unwrap_or_else(|_| Response::Error {
                    message: "the supervisor did not answer in time".into(),
                })
        }
        Err(e) => Response::Error {
            message: format!("cannot parse request {:?}: {e}", line.trim()),
        },
    };
    let written = serde_json::to_string(&response)
        .map_err(std::io::Error::other)
        .and_then(|out| (&stream).write_all(format!("{out}\n").as_bytes()));
    (request.ok(), written)
}

/// Sends `request` to the supervisor of `namespace` and waits for its answer.
pub fn ask(namespace: &str, request: &Request) -> Result<Response, EndpointError> {
    ask_at(&socket_path(namespace), namespace, request)
}

fn ask_at(path: &Path, namespace: &str, request: &Request) -> Result<Response, EndpointError> {
    let io = |error| EndpointError::Io {
        path: path.to_path_buf(),
        error,
    };
    let stream = UnixStream::connect(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound | std::io::ErrorKind::ConnectionRefused => {
            EndpointError::NotRunning {
                namespace: namespace.to_string(),
                path: path.to_path_buf(),
            }
        }
        _ => io(e),
    })?;
    stream.set_read_timeout(Some(REPLY_TIMEOUT)).map_err(io)?;
    let mut line = serde_json::to_string(request).map_err(|e| EndpointError::Protocol {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    line.push('\n');
    (&stream).write_all(line.as_bytes()).map_err(io)?;
    let mut reply = String::new();
    BufReader::new(&stream).read_line(&mut reply).map_err(io)?;
    serde_json::from_str(&reply).map_err(|e| EndpointError::Protocol {
        path: path.to_path_buf(),
        message: format!("{e} in {:?}", reply.trim()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unique_ns(tag: &str) -> String {
        format!("sup-test-{tag}-{}", std::process::id())
    }

    #[test]
    fn request_round_trips_through_the_socket() {
        let ns = unique_ns("rt");
        let (tx, rx) = mpsc::channel::<Incoming>();
        let endpoint = Endpoint::serve(&ns, tx).unwrap();
        let server = std::thread::spawn(move || {
            let (req, back) = rx.recv().unwrap();
            assert_eq!(
                req,
                Request::Restart {
                    name: "perception".into()
                }
            );
            back.send(Response::Done {
                message: "restarted perception".into(),
            })
            .unwrap();
        });
        let reply = ask(
            &ns,
            &Request::Restart {
                name: "perception".into(),
            },
        )
        .unwrap();
        assert_eq!(
            reply,
            Response::Done {
                message: "restarted perception".into()
            }
        );
        server.join().unwrap();
        drop(endpoint);
        assert!(!socket_path(&ns).exists(), "socket file left behind");
    }

    #[test]
    fn second_supervisor_in_namespace_is_refused() {
        let ns = unique_ns("dup");
        let (tx, _rx) = mpsc::channel();
        let _first = Endpoint::serve(&ns, tx.clone()).unwrap();
        let e = Endpoint::serve(&ns, tx)
            .err()
            .expect("second bind must fail");
        assert!(matches!(e, EndpointError::AlreadyRunning { .. }), "{e}");
    }

    #[test]
    fn stale_socket_is_replaced_and_absent_one_is_reported() {
        let ns = unique_ns("stale");
        let path = socket_path(&ns);
        drop(UnixListener::bind(&path).unwrap()); // file stays, nobody listens
        let e = ask(&ns, &Request::Status).unwrap_err();
        assert!(matches!(e, EndpointError::NotRunning { .. }), "{e}");
        let (tx, _rx) = mpsc::channel();
        let ep = Endpoint::serve(&ns, tx).unwrap();
        drop(ep);
        let e = ask(&ns, &Request::Status).unwrap_err().to_string();
        assert!(e.contains("no supervisor"), "{e}");
    }

    #[test]
    fn garbage_request_gets_an_error_reply() {
        let ns = unique_ns("junk");
        let (tx, _rx) = mpsc::channel();
        let _ep = Endpoint::serve(&ns, tx).unwrap();
        let stream = UnixStream::connect(socket_path(&ns)).unwrap();
        (&stream).write_all(b"{\"cmd\":\"explode\"}\n").unwrap();
        let mut reply = String::new();
        BufReader::new(&stream).read_line(&mut reply).unwrap();
        let r: Response = serde_json::from_str(&reply).unwrap();
        assert!(matches!(r, Response::Error { message } if message.contains("explode")));
    }
}
