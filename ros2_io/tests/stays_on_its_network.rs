//! `network = "loopback"` keeps every DDS packet off the machine's other interfaces: in a
//! private network namespace with a veth pair beside `lo`, a raw packet socket on the veth
//! counts RTPS packets while two processes talk. On loopback it sees none; with the veth's own
//! address configured (the control run) it sees discovery go out, so the count can see DDS.

use ros2_io::msg::std_msgs::Float64;
use ros2_io::{Network, Qos, Wire, WireConfig};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const PEER: &str = "DINOBOT_NETWORK_PEER";
const VETH: &str = "dnb0";
const VETH_ADDR: &str = "10.77.0.1";
const TOPIC: &str = "/dinobot/test/network";

fn config(network: &str) -> WireConfig {
    WireConfig {
        domain_id: 0,
        network: Network::parse(network).unwrap(),
    }
}

/// Publishes on TOPIC until stdin closes.
fn run_peer(network: &str) {
    let mut wire = Wire::open(&config(network), "network_peer").unwrap();
    let out = wire.publisher::<Float64>(TOPIC, &Qos::reliable()).unwrap();
    let closed = Arc::new(AtomicBool::new(false));
    let flag = closed.clone();
    std::thread::spawn(move || {
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
        flag.store(true, Ordering::SeqCst);
    });
    while !closed.load(Ordering::SeqCst) {
        out.publish(Float64 { data: 1.5 }).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Counts UDP packets with an RTPS port (7400-7700: domains 0-1) seen on `iface`, either way.
fn count_rtps(iface: &str, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<usize> {
    let name = std::ffi::CString::new(iface).unwrap();
    // SAFETY: plain socket calls on values we own; the buffer outlives every recv.
    unsafe {
        let proto = (libc::ETH_P_ALL as u16).to_be();
        let fd = libc::socket(libc::AF_PACKET, libc::SOCK_RAW, i32::from(proto));
        assert!(fd >= 0, "raw packet socket (needs root)");
        let mut addr: libc::sockaddr_ll = std::mem::zeroed();
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = proto;
        addr.sll_ifindex = libc::if_nametoindex(name.as_ptr()) as i32;
        assert!(addr.sll_ifindex > 0, "no interface {iface}");
        let len = std::mem::size_of::<libc::sockaddr_ll>() as u32;
        assert_eq!(
            libc::bind(fd, &addr as *const _ as *const libc::sockaddr, len),
            0
        );
        let seen = Arc::new(AtomicUsize::new(0));
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 65536];
            while !stop.load(Ordering::SeqCst) {
                let n = libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT);
                if n <= 0 {
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
                if is_rtps(&buf[..n as usize]) {
                    seen.fetch_add(1, Ordering::SeqCst);
                }
            }
            libc::close(fd);
            seen.load(Ordering::SeqCst)
        })
    }
}

fn is_rtps(frame: &[u8]) -> bool {
    if frame.len() < 14 + 20 + 8 || frame[12..14] != [0x08, 0x00] || frame[14 + 9] != 17 {
        return false;
    }
    let udp = 14 + usize::from(frame[14] & 0x0f) * 4;
    let port = |at: usize| u16::from_be_bytes([frame[at], frame[at + 1]]);
    frame.len() >= udp + 4
        && [port(udp), port(udp + 2)]
            .iter()
            .any(|p| (7400..=7700).contains(p))
}

/// Runs the exchange on `network` for at least two seconds; returns whether the sample came
/// and the RTPS packets the veth saw meanwhile.
fn exchange(network: &str) -> (bool, usize) {
    let stop = Arc::new(AtomicBool::new(false));
    let counter = count_rtps(VETH, stop.clone());
    let mut peer = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "loopback_traffic_never_reaches_another_interface",
            "--nocapture",
        ])
        .env(PEER, network)
        .stdin(Stdio::piped())
        .spawn()
        .unwrap();
    let mut wire = Wire::open(&config(network), "network_test").unwrap();
    let sub = wire
        .subscription::<Float64>(TOPIC, &Qos::reliable())
        .unwrap();
    let start = Instant::now();
    let mut got = false;
    while start.elapsed() < Duration::from_secs(2)
        || (!got && start.elapsed() < Duration::from_secs(20))
    {
        got |= sub
            .take_latest()
            .unwrap()
            .is_some_and(|r| r.message.data == 1.5);
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(peer.stdin.take());
    let _ = peer.wait();
    drop(wire);
    stop.store(true, Ordering::SeqCst);
    (got, counter.join().unwrap())
}

#[test]
fn loopback_traffic_never_reaches_another_interface() {
    if let Ok(network) = std::env::var(PEER) {
        return run_peer(&network);
    }
    if ros2_io::netns::isolate("loopback_traffic_never_reaches_another_interface") {
        return;
    }
    if !ros2_io::netns::inside() {
        eprintln!("skipped: adding a veth needs the private network namespace (root)");
        return;
    }
    let sh = |cmd: &str| {
        assert!(
            Command::new("sh")
                .args(["-c", cmd])
                .status()
                .unwrap()
                .success(),
            "{cmd}"
        )
    };
    sh(&format!(
        "ip link add {VETH} type veth peer name dnb1 && ip addr add {VETH_ADDR}/24 dev {VETH} \
         && ip link set {VETH} up && ip link set dnb1 up"
    ));

    let (got, packets) = exchange("loopback");
    eprintln!("network = \"loopback\": {packets} RTPS packets on {VETH}");
    assert!(got, "the sample did not cross on loopback");
    assert_eq!(
        packets, 0,
        "{packets} RTPS packets on {VETH} with network = \"loopback\""
    );

    let (got, packets) = exchange(VETH_ADDR);
    eprintln!("network = \"{VETH_ADDR}\": {packets} RTPS packets on {VETH}");
    assert!(got, "the sample did not cross on {VETH_ADDR}");
    assert!(
        packets > 0,
        "the counter saw no RTPS packet on {VETH} configured as the network"
    );
}
