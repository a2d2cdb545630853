//! Byte transports to the robot: a serial port (8N1, no flow control) or a TCP socket
//! (MobileSim/AMRISim on port 8101), behind one [`Transport`] trait.
//!
//! [`RobotEndpoint`] is the user-facing address (`serial:/dev/ttyUSB0`,
//! `serial:/dev/ttyUSB0@38400`, `tcp:HOST:PORT`); [`open`] turns it into a transport. A
//! transport can also wrap an already open `TTYPort` (the in-process simulator over a pty
//! pair) or `TcpStream`.

use std::io::{self, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};
use thiserror::Error;

/// ARCOS always starts at 9600 baud.
pub const DEFAULT_BAUD: u32 = 9600;
/// The MobileSim/AMRISim robot port.
pub const DEFAULT_TCP_PORT: u16 = 8101;

const ALLOWED_FORMS: &str = "serial:/dev/ttyUSB0, serial:/dev/ttyUSB0@38400 or tcp:HOST:PORT";

/// Where the robot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RobotEndpoint {
    Serial { path: String, baud: u32 },
    Tcp { host: String, port: u16 },
}

/// Errors parsing an endpoint string.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EndpointError {
    #[error("robot endpoint {0:?}: unknown scheme; allowed forms: {ALLOWED_FORMS}")]
    UnknownScheme(String),
    #[error("robot endpoint {0:?}: empty device path; allowed forms: {ALLOWED_FORMS}")]
    EmptyPath(String),
    #[error("robot endpoint {0:?}: baud {1:?} is not a positive integer; allowed forms: {ALLOWED_FORMS}")]
    BadBaud(String, String),
    #[error("robot endpoint {0:?}: expected HOST:PORT with a port 1–65535; allowed forms: {ALLOWED_FORMS}")]
    BadHostPort(String),
}

impl RobotEndpoint {
    /// Parses `serial:PATH[@BAUD]` or `tcp:HOST:PORT`.
    pub fn parse(s: &str) -> Result<Self, EndpointError> {
        if let Some(rest) = s.strip_prefix("serial:") {
            let (path, baud) = match rest.rsplit_once('@') {
                Some((p, b)) => {
                    let baud = b
                        .parse::<u32>()
                        .ok()
                        .filter(|&b| b > 0)
                        .ok_or_else(|| EndpointError::BadBaud(s.into(), b.into()))?;
                    (p, baud)
                }
                None => (rest, DEFAULT_BAUD),
            };
            if path.is_empty() {
                return Err(EndpointError::EmptyPath(s.into()));
            }
            Ok(Self::Serial {
                path: path.into(),
                baud,
            })
        } else if let Some(rest) = s.strip_prefix("tcp:") {
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| EndpointError::BadHostPort(s.into()))?;
            let port = port
                .parse::<u16>()
                .ok()
                .filter(|&p| p > 0)
                .ok_or_else(|| EndpointError::BadHostPort(s.into()))?;
            // Allow bracketed IPv6 literals: tcp:[::1]:8101.
            let host = host.trim_start_matches('[').trim_end_matches(']');
            if host.is_empty() {
                return Err(EndpointError::BadHostPort(s.into()));
            }
            Ok(Self::Tcp {
                host: host.into(),
                port,
            })
        } else {
            Err(EndpointError::UnknownScheme(s.into()))
        }
    }
}

impl std::fmt::Display for RobotEndpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Serial { path, baud } => write!(f, "serial:{path}@{baud}"),
            Self::Tcp { host, port } if host.contains(':') => write!(f, "tcp:[{host}]:{port}"),
            Self::Tcp { host, port } => write!(f, "tcp:{host}:{port}"),
        }
    }
}

impl std::str::FromStr for RobotEndpoint {
    type Err = EndpointError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

/// Errors opening a transport.
#[derive(Debug, Error)]
pub enum TransportError {
    #[error("opening serial port {path}: {source}")]
    Serial {
        path: String,
        source: serialport::Error,
    },
    #[error("connecting to {addr}: {source}")]
    Tcp { addr: String, source: io::Error },
}

/// A byte pipe to the robot.
pub trait Transport: Send {
    /// Reads what is available, waiting at most `timeout`; `Ok(0)` means nothing arrived.
    /// A closed peer is an error (`UnexpectedEof`), never `Ok(0)`.
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    fn write_all(&mut self, data: &[u8]) -> io::Result<()>;
    /// Changes the line speed (serial only; a no-op for TCP).
    fn set_baud(&mut self, baud: u32) -> io::Result<()>;
    /// Human-readable peer description for logs.
    fn describe(&self) -> String;
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

/// Serial port transport.
pub struct SerialTransport {
    port: TTYPort,
    name: String,
}

/// Write timeout: a 200-byte frame takes 210 ms at 9600 baud, so 500 ms is a stuck port.
const SERIAL_WRITE_TIMEOUT: Duration = Duration::from_millis(500);

impl SerialTransport {
    /// Opens `path` at `baud`, 8N1, no flow control, discarding stale input.
    pub fn open(path: &str, baud: u32) -> Result<Self, TransportError> {
        let port = serialport::new(path, baud)
            .data_bits(DataBits::Eight)
            .parity(Parity::None)
            .stop_bits(StopBits::One)
            .flow_control(FlowControl::None)
            .timeout(SERIAL_WRITE_TIMEOUT)
            .open_native()
            .map_err(|source| TransportError::Serial {
                path: path.into(),
                source,
            })?;
        // Bytes left from an earlier session would only confuse the handshake.
        let _ = port.clear(ClearBuffer::All);
        Ok(Self {
            port,
            name: path.into(),
        })
    }

    /// Wraps an open port (e.g. one side of `TTYPort::pair()`).
    pub fn from_port(port: TTYPort) -> Self {
        let name = port.name().unwrap_or_else(|| "pty".into());
        Self { port, name }
    }
}

impl Drop for SerialTransport {
    fn drop(&mut self) {
        // Release TIOCEXCL so the same device can be reopened by the reconnect logic even
        // while another descriptor (the simulator's pty slave) keeps the tty alive.
        let _ = self.port.set_exclusive(false);
    }
}

impl Transport for SerialTransport {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        self.port
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(io::Error::from)?;
        let r = self.port.read(buf);
        let _ = self.port.set_timeout(SERIAL_WRITE_TIMEOUT);
        match r {
            Ok(n) => Ok(n),
            Err(e) if is_timeout(&e) => Ok(0),
            Err(e) => Err(e),
        }
    }
    fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
        Write::write_all(&mut self.port, data)
    }
    fn set_baud(&mut self, baud: u32) -> io::Result<()> {
        self.port.set_baud_rate(baud).map_err(io::Error::from)
    }
    fn describe(&self) -> String {
        format!("serial:{}", self.name)
    }
}

/// TCP transport (MobileSim, AMRISim, the emulator's `serve_tcp`).
pub struct TcpTransport {
    stream: TcpStream,
    peer: String,
}

/// How long to wait for a TCP connection before giving up.
const TCP_CONNECT_TIMEOUT: Duration = Duration::from_secs(2);

impl TcpTransport {
    pub fn connect(host: &str, port: u16) -> Result<Self, TransportError> {
        let addr = format!("{host}:{port}");
        let err = |source| TransportError::Tcp {
            addr: addr.clone(),
            source,
        };
        let mut last = io::Error::new(io::ErrorKind::NotFound, "no address resolved");
        for a in (host, port).to_socket_addrs().map_err(err)? {
            match TcpStream::connect_timeout(&a, TCP_CONNECT_TIMEOUT) {
                Ok(s) => return Self::from_stream(s).map_err(err),
                Err(e) => last = e,
            }
        }
        Err(err(last))
    }

    /// Wraps a connected stream; sets TCP_NODELAY (6-byte commands must not wait for Nagle).
    pub fn from_stream(stream: TcpStream) -> io::Result<Self> {
        stream.set_nodelay(true)?;
        stream.set_write_timeout(Some(Duration::from_millis(500)))?;
        let peer = stream
            .peer_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|_| "?".into());
        Ok(Self { stream, peer })
    }
}

impl Transport for TcpTransport {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        self.stream
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))?;
        match self.stream.read(buf) {
            Ok(0) if !buf.is_empty() => {
                Err(io::Error::new(io::ErrorKind::UnexpectedEof, "peer closed"))
            }
            Ok(n) => Ok(n),
            Err(e) if is_timeout(&e) => Ok(0),
            Err(e) => Err(e),
        }
    }
    fn write_all(&mut self, data: &[u8]) -> io::Result<()> {
        Write::write_all(&mut self.stream, data)
    }
    fn set_baud(&mut self, _baud: u32) -> io::Result<()> {
        Ok(())
    }
    fn describe(&self) -> String {
        format!("tcp:{}", self.peer)
    }
}

/// Opens the transport an endpoint names.
pub fn open(endpoint: &RobotEndpoint) -> Result<Box<dyn Transport>, TransportError> {
    Ok(match endpoint {
        RobotEndpoint::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud)?),
        RobotEndpoint::Tcp { host, port } => Box::new(TcpTransport::connect(host, *port)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_allowed_forms() {
        assert_eq!(
            RobotEndpoint::parse("serial:/dev/ttyUSB0"),
            Ok(RobotEndpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 9600
            })
        );
        assert_eq!(
            RobotEndpoint::parse("serial:/dev/ttyUSB0@115200"),
            Ok(RobotEndpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 115200
            })
        );
        assert_eq!(
            RobotEndpoint::parse("tcp:127.0.0.1:8101"),
            Ok(RobotEndpoint::Tcp {
                host: "127.0.0.1".into(),
                port: 8101
            })
        );
        assert_eq!(
            RobotEndpoint::parse("tcp:[::1]:8101"),
            Ok(RobotEndpoint::Tcp {
                host: "::1".into(),
                port: 8101
            })
        );
    }

    #[test]
    fn display_parses_back() {
        for s in [
            "serial:/dev/pts/3@9600",
            "tcp:localhost:8101",
            "tcp:[::1]:9",
        ] {
            let e = RobotEndpoint::parse(s).unwrap();
            assert_eq!(RobotEndpoint::parse(&e.to_string()), Ok(e));
        }
    }

    #[test]
    fn errors_name_the_allowed_forms() {
        for bad in [
            "usb:/dev/x",
            "serial:",
            "serial:/dev/x@fast",
            "serial:/dev/x@0",
            "tcp:host",
            "tcp::8101",
            "tcp:h:0",
            "tcp:h:70000",
        ] {
            let e = RobotEndpoint::parse(bad).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains("tcp:HOST:PORT") && msg.contains(bad), "{msg}");
        }
    }
}
