//! Loopback fixtures shared by the integration tests: an emulated robot in a thread, a gateway
//! in a thread, and a bare UDP "robot" the test drives frame by frame.
#![allow(dead_code)]

use std::cell::Cell;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use tt4_hw_gateway::auth::{Auth, Key};
use tt4_hw_gateway::emulator::{Emulator, EmulatorConfig, EmulatorControl, EmulatorReport};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::gateway::{self, CycleHook, Gateway, GatewayConfig, GatewayReport};
use tt4_hw_gateway::pilot::Pilot;
use tt4_hw_gateway::protocol::{Frame, Header, MAX_FRAME_LEN, SensorFrame, status};
use tt4_hw_gateway::signal::StopSignal;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::RandomizationConfig;

/// Wall time of one cycle in the tests: five times faster than the robot.
pub const PERIOD: Duration = Duration::from_millis(20);

pub fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

/// The pre-shared key of the tests' robot and gateway.
pub fn test_key() -> Key {
    Key::from_bytes(*b"tt4-cluster integration test key")
}

pub fn test_auth() -> Auth {
    Auth::keyed(&[test_key()])
}

/// An emulated robot running in a thread.
pub struct RobotThread {
    pub addr: SocketAddr,
    pub control: Arc<EmulatorControl>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<EmulatorReport>>,
}

impl RobotThread {
    /// An emulated robot with the tests' key.
    pub fn start(faults: FaultConfig, base: usize) -> Self {
        Self::start_robot(faults, RandomizationConfig::default(), base, test_auth())
    }

    /// An emulated robot with the tests' key.
    pub fn start_with(faults: FaultConfig, base: usize, auth: Auth) -> Self {
        Self::start_robot(faults, RandomizationConfig::default(), base, auth)
    }

    /// An emulated robot that is not the nominal model: drawn from `randomization`.
    pub fn start_robot(
        faults: FaultConfig,
        randomization: RandomizationConfig,
        base: usize,
        auth: Auth,
    ) -> Self {
        Self::start_robot_at(faults, randomization, base, auth, PERIOD)
    }

    /// [`RobotThread::start_robot`] with cycles of `period` wall time.
    pub fn start_robot_at(
        faults: FaultConfig,
        randomization: RandomizationConfig,
        base: usize,
        auth: Auth,
        period: Duration,
    ) -> Self {
        let mut emulator = Emulator::bind(EmulatorConfig {
            listen: loopback(),
            period,
            base,
            faults,
            sim: SimConfig::default(),
            randomization,
            // A bound for every test: 60 s of wall time at most.
            max_cycles: Some(3000),
            auth,
        })
        .expect("emulator");
        let addr = emulator.local_addr().unwrap();
        let control = emulator.control();
        let (stop_signal, stop) = StopSignal::manual();
        let thread = std::thread::spawn(move || emulator.run(&stop_signal).expect("emulator run"));
        Self {
            addr,
            control,
            stop,
            thread: Some(thread),
        }
    }

    pub fn finish(mut self) -> EmulatorReport {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().expect("emulator thread")
    }
}

impl Drop for RobotThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The gateway's configuration for a robot at `robot`, at the test period, with the tests' key.
pub fn gateway_config(robot: SocketAddr) -> GatewayConfig {
    let mut c = GatewayConfig::new(robot, &SimConfig::default(), test_auth());
    c.period = PERIOD;
    c.max_age = 2 * PERIOD;
    c.log_every = 0;
    c
}

/// A gateway running `cycles` cycles in a thread.
pub fn run_gateway(
    config: GatewayConfig,
    pilot: Box<dyn Pilot>,
    cycles: u64,
) -> JoinHandle<GatewayReport> {
    let mut gw = Gateway::new(config, pilot).expect("gateway");
    std::thread::spawn(move || {
        let (stop, _) = StopSignal::manual();
        gateway::run(&mut gw, &stop, None::<&mut dyn CycleHook>, Some(cycles)).expect("gateway run")
    })
}

/// A bare robot socket the test drives by hand. Like the robot, it answers the session of the
/// newest gateway frame it received ([`FakeRobot::recv`]).
pub struct FakeRobot {
    pub socket: UdpSocket,
    pub auth: Auth,
    pub session: u32,
    pub gateway_session: Cell<u32>,
    pub seq: u32,
    pub clock_us: u64,
}

impl FakeRobot {
    pub fn bind(ip: [u8; 4]) -> Self {
        let socket = UdpSocket::bind(SocketAddr::from((ip, 0))).expect("fake robot socket");
        socket
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        Self {
            socket,
            auth: test_auth(),
            session: 0x0B07_0001,
            gateway_session: Cell::new(0),
            seq: 0,
            clock_us: 1_000,
        }
    }

    /// A reboot: a new session, and sequence numbers and clock from the start.
    pub fn reboot(&mut self) {
        self.session += 1;
        self.seq = 0;
        self.clock_us = 1_000;
    }

    pub fn addr(&self) -> SocketAddr {
        self.socket.local_addr().unwrap()
    }

    /// The next valid sensor frame (robot at rest on face 0, motors at nominal).
    pub fn next_frame(&mut self) -> SensorFrame {
        self.seq += 1;
        self.clock_us += PERIOD.as_micros() as u64;
        SensorFrame {
            header: Header {
                session: self.session,
                peer_session: self.gateway_session.get(),
                seq: self.seq,
                timestamp_us: self.clock_us,
            },
            acc: [-5.5, -5.66, -5.5, -5.66, -5.5, -5.66],
            encoders: [0.5986; 24],
            status: status::EMULATED,
            battery_v: 12.5,
        }
    }

    pub fn send(&self, frame: &SensorFrame, to: SocketAddr) {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = frame.encode(&mut buf, &self.auth);
        self.socket.send_to(&buf[..n], to).unwrap();
    }

    pub fn send_raw(&self, bytes: &[u8], to: SocketAddr) {
        self.socket.send_to(bytes, to).unwrap();
    }

    /// The next datagram from the gateway, decoded; its session is the one to answer.
    pub fn recv(&self) -> Frame {
        let mut buf = [0u8; 512];
        let (n, _) = self
            .socket
            .recv_from(&mut buf)
            .expect("a frame from the gateway");
        let frame = tt4_hw_gateway::protocol::decode(&buf[..n], &self.auth)
            .expect("a valid frame from the gateway");
        if let Frame::Gateway(g) = &frame {
            self.gateway_session.set(g.header().session);
        }
        frame
    }
}
