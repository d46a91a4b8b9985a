//! Byte transports under the driver: a serial port (a real pgII, or the simulator's pty), TCP
//! and an in-memory pair.
//!
//! Every transport becomes the same [`Link`]: a channel of received chunks and a channel of
//! lines to send. The driver thus has one code path whatever the wire, which is what lets the
//! hardware-in-the-loop tests exercise exactly the code that runs against the instrument.

use crate::device::goniometer::DeviceError;
use std::io::{ErrorKind, Read, Write};
use std::time::Duration;
use tokio::sync::mpsc;

/// Chunks in flight per direction; bounded so a stalled peer exerts back-pressure.
const LINK_DEPTH: usize = 256;

/// The two directions of an open connection.
pub struct Link {
    /// Received bytes in arbitrary chunks; an `Err` ends the stream.
    pub rx: mpsc::Receiver<Result<Vec<u8>, String>>,
    /// Bytes to send.
    pub tx: mpsc::Sender<Vec<u8>>,
}

/// Something the driver can open a [`Link`] over.
pub trait Transport: Send {
    /// "serial /dev/pts/5 @ 115200" and so on, for logs and provenance.
    fn describe(&self) -> String;
    /// Opens the connection. Must be called inside a tokio runtime.
    fn open(self: Box<Self>) -> Result<Link, DeviceError>;
}

/// A serial port through `serialport` (no libudev): a blocking reader thread and a blocking
/// writer thread bridged to the async side by channels.
pub struct SerialTransport {
    pub path: String,
    pub baud: u32,
}

impl Transport for SerialTransport {
    fn describe(&self) -> String {
        format!("serial {} @ {}", self.path, self.baud)
    }

    fn open(self: Box<Self>) -> Result<Link, DeviceError> {
        let port = serialport::new(&self.path, self.baud)
            .timeout(Duration::from_millis(100))
            .open_native()
            .map_err(|e| DeviceError::Transport(format!("{}: {e}", self.path)))?;
        let reader = port
            .try_clone_native()
            .map_err(|e| DeviceError::Transport(format!("{}: {e}", self.path)))?;
        Ok(spawn_blocking_link(reader, port))
    }
}

/// Bridges a blocking reader/writer pair to a [`Link`] with two threads.
pub fn spawn_blocking_link<R, W>(mut reader: R, mut writer: W) -> Link
where
    R: Read + Send + 'static,
    W: Write + Send + 'static,
{
    let (in_tx, in_rx) = mpsc::channel(LINK_DEPTH);
    let (out_tx, mut out_rx) = mpsc::channel::<Vec<u8>>(LINK_DEPTH);
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 8192];
        loop {
            match reader.read(&mut buf) {
                Ok(0) => {
                    let _ = in_tx.blocking_send(Err("end of file".to_string()));
                    return;
                }
                Ok(n) => {
                    if in_tx.blocking_send(Ok(buf[..n].to_vec())).is_err() {
                        return;
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                    if in_tx.is_closed() {
                        return;
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => {
                    let _ = in_tx.blocking_send(Err(e.to_string()));
                    return;
                }
            }
        }
    });
    std::thread::spawn(move || {
        while let Some(bytes) = out_rx.blocking_recv() {
            let mut off = 0;
            while off < bytes.len() {
                match writer.write(&bytes[off..]) {
                    Ok(0) => return,
                    Ok(k) => off += k,
                    Err(e)
                        if matches!(
                            e.kind(),
                            ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                        ) => {}
                    Err(_) => return,
                }
            }
        }
    });
    Link {
        rx: in_rx,
        tx: out_tx,
    }
}

/// TCP, e.g. the simulator's `--tcp 127.0.0.1:0` or a serial-to-Ethernet bridge.
pub struct TcpTransport {
    pub addr: String,
}

impl Transport for TcpTransport {
    fn describe(&self) -> String {
        format!("tcp {}", self.addr)
    }

    fn open(self: Box<Self>) -> Result<Link, DeviceError> {
        let s = std::net::TcpStream::connect(&self.addr)
            .map_err(|e| DeviceError::Transport(format!("{}: {e}", self.addr)))?;
        let _ = s.set_nodelay(true);
        // As for the serial port: the reader thread wakes now and then, so it notices a
        // dropped driver and lets the socket close (a device that serves one client at a time
        // would otherwise wait for ever behind a connection nobody uses).
        s.set_read_timeout(Some(Duration::from_millis(100)))
            .map_err(|e| DeviceError::Transport(format!("{}: {e}", self.addr)))?;
        let r = s
            .try_clone()
            .map_err(|e| DeviceError::Transport(format!("{}: {e}", self.addr)))?;
        Ok(spawn_blocking_link(ClosingReader(r), s))
    }
}

/// The reading half of a TCP link; it shuts the whole connection down when the link's reader
/// ends, so the peer sees the end even while the writing half still waits for its channel.
struct ClosingReader(std::net::TcpStream);

impl Read for ClosingReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.0.read(buf)
    }
}

impl Drop for ClosingReader {
    fn drop(&mut self) {
        let _ = self.0.shutdown(std::net::Shutdown::Both);
    }
}

/// An in-memory link: the driver's [`Link`] and the peer's ends, for tests and embedding.
pub struct MemoryTransport {
    link: Link,
}

/// The device side of a [`MemoryTransport`].
pub struct MemoryPeer {
    /// What the driver sent.
    pub rx: mpsc::Receiver<Vec<u8>>,
    /// Bytes for the driver to receive.
    pub tx: mpsc::Sender<Result<Vec<u8>, String>>,
}

impl MemoryTransport {
    /// A connected pair.
    pub fn pair() -> (MemoryTransport, MemoryPeer) {
        let (in_tx, in_rx) = mpsc::channel(LINK_DEPTH);
        let (out_tx, out_rx) = mpsc::channel(LINK_DEPTH);
        (
            MemoryTransport {
                link: Link {
                    rx: in_rx,
                    tx: out_tx,
                },
            },
            MemoryPeer {
                rx: out_rx,
                tx: in_tx,
            },
        )
    }
}

impl Transport for MemoryTransport {
    fn describe(&self) -> String {
        "memory".to_string()
    }
    fn open(self: Box<Self>) -> Result<Link, DeviceError> {
        Ok(self.link)
    }
}
