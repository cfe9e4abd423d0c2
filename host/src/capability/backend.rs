//! The backend trait (what serves perception and arm: the simulator, a real robot bridge) and
//! the worker that runs it on its own thread so a hung backend costs a timeout, not the host.

use serde::{Deserialize, Serialize};
use std::any::Any;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// A point or vector in the robot frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Vec3 {
    /// Forward.
    pub x: f64,
    /// Left.
    pub y: f64,
    /// Up; the table top is 0.
    pub z: f64,
}

/// A tool pose: tip position (metres) and roll/pitch/yaw (radians).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Forward.
    pub x: f64,
    /// Left.
    pub y: f64,
    /// Up.
    pub z: f64,
    /// Rotation about x.
    pub roll: f64,
    /// Rotation about y.
    pub pitch: f64,
    /// Rotation about z.
    pub yaw: f64,
}

impl Pose {
    /// Every component, for finiteness checks.
    pub fn components(&self) -> [f64; 6] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]
    }
}

/// One open-vocabulary detection: label, score and box `[x0, y0, x1, y1]` in pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// What the detector calls it ("red block").
    pub label: String,
    /// Confidence in [0, 1].
    pub score: f64,
    /// Pixel box.
    pub bbox: [f64; 4],
}

/// The pinhole camera the boxes and depths refer to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length x (pixels).
    pub fx: f64,
    /// Focal length y (pixels).
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// Gripper open/closed and whether it holds something.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GripperState {
    /// Fingers closed.
    pub closed: bool,
    /// Something between the fingers.
    pub holding: bool,
}

/// The evaluator's judgement of a step.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Verdict {
    /// Whether the step achieved its purpose.
    pub success: bool,
    /// Why not, or what was observed.
    pub feedback: String,
}

/// A site a mobile base can drive to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Site {
    /// The name `navigate` takes.
    pub name: String,
    /// The room it is in.
    pub room: String,
    /// Free text.
    pub description: String,
}

/// A face seen and identified.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Face {
    /// The identity ("alice").
    pub id: String,
    /// Confidence in [0, 1].
    pub score: f64,
    /// The person's pixel box `[x0, y0, x1, y1]`.
    pub bbox: [f64; 4],
}

/// The refusal of a backend without a mobile base or face detector.
fn no_base(what: &str) -> BackendError {
    BackendError::Refused(format!("this robot has no {what}"))
}

/// A backend's answer when it did not do what was asked.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BackendError {
    /// The world refused the command (unreachable, collision, out of the image): expected.
    #[error("{0}")]
    Refused(String),
    /// The backend itself failed (driver error, disconnected).
    #[error("{0}")]
    Failed(String),
}

/// What serves the perception, arm and evaluator capabilities. Implementations: the simulator,
/// the mock, a real robot bridge. The host has already checked every arm command against the
/// robot's safety envelope; a backend may refuse more.
pub trait Backend: Send + 'static {
    /// Every visible object matching `query`.
    fn detect(&mut self, query: &str) -> Result<Vec<Detection>, BackendError>;
    /// The robot-frame point seen at pixel `(u, v)`.
    fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<Vec3, BackendError>;
    /// Depth along the optical axis at pixel `(u, v)`, metres.
    fn depth_at(&mut self, u: f64, v: f64) -> Result<f64, BackendError>;
    /// The camera model.
    fn camera(&mut self) -> CameraInfo;
    /// Linear tool motion.
    fn move_linear(&mut self, target: Pose, speed: f64) -> Result<(), BackendError>;
    /// Open the gripper.
    fn open_gripper(&mut self) -> Result<GripperState, BackendError>;
    /// Close the gripper.
    fn close_gripper(&mut self) -> Result<GripperState, BackendError>;
    /// The gripper's state.
    fn gripper(&mut self) -> Result<GripperState, BackendError>;
    /// Move to the home pose.
    fn home(&mut self) -> Result<(), BackendError>;
    /// The current tool pose.
    fn pose(&mut self) -> Result<Pose, BackendError>;
    /// Judge the step just done, if this backend can.
    fn assess(&mut self, _context: &str) -> Option<Verdict> {
        None
    }
    /// Mobile base: every site it can drive to.
    fn sites(&mut self) -> Result<Vec<Site>, BackendError> {
        Err(no_base("mobile base"))
    }
    /// Mobile base: the site it is at.
    fn current_site(&mut self) -> Result<Option<String>, BackendError> {
        Err(no_base("mobile base"))
    }
    /// Mobile base: drive to a site and dock there.
    fn navigate(&mut self, _site: &str) -> Result<(), BackendError> {
        Err(no_base("mobile base"))
    }
    /// Mobile base: bring a robot-frame point to the arm's working point.
    fn approach(&mut self, _target: Vec3) -> Result<(), BackendError> {
        Err(no_base("mobile base"))
    }
    /// Mobile base: follow the person at a robot-frame point; the site where they stopped.
    fn follow(&mut self, _target: Vec3) -> Result<String, BackendError> {
        Err(no_base("mobile base"))
    }
    /// Faces in view, identified.
    fn faces(&mut self) -> Result<Vec<Face>, BackendError> {
        Err(no_base("face detector"))
    }
    /// An out-of-band protective stop, callable from any thread even while the backend's own
    /// thread is stuck (a real robot's stop line). Called after any fault in a skill.
    fn stopper(&self) -> Arc<dyn Fn() + Send + Sync> {
        Arc::new(|| {})
    }
    /// For downcasting to a concrete backend (the simulator's state, in tests and `--state`).
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

/// Why a capability call did not reach an answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WorkerError {
    /// The backend did not answer in time; it is now considered hung.
    #[error("the backend did not answer within {0} ms")]
    Timeout(u64),
    /// The backend hung earlier or its thread ended.
    #[error("the backend is unavailable: {0}")]
    Unavailable(String),
}

type Job = Box<dyn FnOnce(&mut dyn Backend) + Send>;

/// How long either side of the backend hand-off spins before sleeping. A skill's capability
/// calls come in quick succession; waking a sleeping thread costs tens of microseconds on a
/// 2-core machine (measured: half of a validated skill call's time), a short spin does not.
const SPIN: Duration = Duration::from_micros(200);

/// The worker's next job: spin briefly after the previous one, then sleep until one comes.
fn next_job(queue: &mpsc::Receiver<Job>) -> Option<Job> {
    let started = Instant::now();
    loop {
        match queue.try_recv() {
            Ok(job) => return Some(job),
            Err(mpsc::TryRecvError::Disconnected) => return None,
            Err(mpsc::TryRecvError::Empty) if started.elapsed() < SPIN => std::hint::spin_loop(),
            Err(mpsc::TryRecvError::Empty) => return queue.recv().ok(),
        }
    }
}

/// The caller's wait for an answer: spin briefly, then sleep until it comes or `timeout` ends.
fn wait_answer<R>(answer: &mpsc::Receiver<R>, timeout: Duration) -> Result<R, mpsc::RecvTimeoutError> {
    let started = Instant::now();
    loop {
        match answer.try_recv() {
            Ok(value) => return Ok(value),
            Err(mpsc::TryRecvError::Disconnected) => return Err(mpsc::RecvTimeoutError::Disconnected),
            Err(mpsc::TryRecvError::Empty) if started.elapsed() < SPIN.min(timeout) => std::hint::spin_loop(),
            Err(mpsc::TryRecvError::Empty) => return answer.recv_timeout(timeout.saturating_sub(started.elapsed())),
        }
    }
}

/// Runs a backend on its own thread; every call waits at most `timeout`.
pub struct BackendWorker {
    jobs: mpsc::Sender<Job>,
    timeout: Duration,
    hung: Arc<AtomicBool>,
    stop: Arc<dyn Fn() + Send + Sync>,
}

impl BackendWorker {
    /// Start the worker thread owning `backend`.
    pub fn spawn(backend: Box<dyn Backend>, timeout: Duration) -> Self {
        let stop = backend.stopper();
        let (jobs, queue) = mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name("lightplanner-backend".into())
            .spawn(move || {
                let mut backend = backend;
                while let Some(job) = next_job(&queue) {
                    job(backend.as_mut());
                }
            })
            .expect("spawn backend thread");
        Self { jobs, timeout, hung: Arc::new(AtomicBool::new(false)), stop }
    }

    /// Run `f` on the backend and wait for its answer, at most the timeout.
    pub fn call<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut dyn Backend) -> R + Send + 'static,
    ) -> Result<R, WorkerError> {
        if self.hung.load(Ordering::Acquire) {
            return Err(WorkerError::Unavailable("it stopped answering earlier in this session".into()));
        }
        let (reply, answer) = mpsc::sync_channel(1);
        let job: Job = Box::new(move |backend| {
            let _ = reply.send(f(backend));
        });
        if self.jobs.send(job).is_err() {
            return Err(WorkerError::Unavailable("its thread has ended".into()));
        }
        match wait_answer(&answer, self.timeout) {
            Ok(value) => Ok(value),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                self.hung.store(true, Ordering::Release);
                self.halt();
                Err(WorkerError::Timeout(self.timeout.as_millis() as u64))
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(WorkerError::Unavailable("it panicked".into())),
        }
    }

    /// The protective stop itself, for a caller on another thread (the emergency stop).
    pub fn stopper(&self) -> Arc<dyn Fn() + Send + Sync> {
        self.stop.clone()
    }

    /// Protective stop, out of band: works even when the backend thread is stuck.
    pub fn halt(&self) {
        (self.stop)();
    }

    /// Whether the backend stopped answering.
    pub fn is_hung(&self) -> bool {
        self.hung.load(Ordering::Acquire)
    }
}
