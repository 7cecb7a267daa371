//! The worker's iceoryx2 wiring: one publish-subscribe service per handoff, one event service
//! (a "doorbell") per receiving process, all named under `hugs/<worker id>/`.
//!
//! Every service is opened with the same settings by every process ([`pubsub`]): no safe
//! overflow (a full subscriber buffer holds the publisher back instead of losing the oldest
//! sample), buffers far larger than the in-flight window the prior enforces, and room for the
//! extra ports a restarted stage opens before the dead one is cleaned up. A sender loans a sample
//! in shared memory, writes the payload into it once and sends it; receivers read it in place;
//! then the sender rings the doorbells of the receiving processes, which sleep on them
//! (`Listener::timed_wait`) instead of polling.

use std::fmt::Debug;
use std::time::Duration;

use anyhow::anyhow;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// The service type: inter-process, shared memory.
pub type Svc = ipc::Service;

/// Samples a subscriber can hold unread; the prior keeps far fewer in flight.
pub const BUFFER: usize = 256;
const MAX_PUBLISHERS: usize = 16;
const MAX_SUBSCRIBERS: usize = 8;
const MAX_NODES: usize = 64;

fn ierr(what: &str) -> impl Fn(&dyn Debug) -> anyhow::Error + '_ {
    move |e| anyhow!("iceoryx2: {what}: {e:?}")
}

/// A node of this process, without iceoryx2's own signal handling (SIGTERM and SIGINT keep
/// their default meaning).
pub fn node(name: &str) -> anyhow::Result<Node<Svc>> {
    let n = NodeName::new(name).map_err(|e| ierr(name)(&e))?;
    NodeBuilder::new()
        .name(&n)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| ierr(name)(&e))
}

/// The service names of one worker.
#[derive(Clone, Debug)]
pub struct Names {
    worker: String,
}

impl Names {
    /// The names of worker `worker_id`.
    pub fn new(worker_id: &str) -> Self {
        Names { worker: worker_id.to_string() }
    }

    fn name(&self, tail: &str) -> String {
        format!("hugs/{}/{tail}", self.worker)
    }

    /// Supervisor → prior, sink: job tickets.
    pub fn tickets(&self) -> String {
        self.name("tickets")
    }
    /// Prior → optimizer `k`.
    pub fn attempts(&self, k: u32) -> String {
        self.name(&format!("attempts/{k}"))
    }
    /// Optimizers → filter (and the prior, for its flow control).
    pub fn optimized(&self) -> String {
        self.name("optimized")
    }
    /// Filter → sink (and the prior).
    pub fn validated(&self) -> String {
        self.name("validated")
    }
    /// Sink → supervisor: shards written.
    pub fn done(&self) -> String {
        self.name("done")
    }
    /// Stages → supervisor: ready.
    pub fn ready(&self) -> String {
        self.name("ready")
    }
    /// The doorbell of a receiving process (`prior`, `optimize-<k>`, `filter`, `sink`,
    /// `supervisor`).
    pub fn bell(&self, who: &str) -> String {
        self.name(&format!("bell/{who}"))
    }
}

/// Opens (or creates) a publish-subscribe service with the factory's settings.
pub fn pubsub<T: Debug + ZeroCopySend>(
    node: &Node<Svc>,
    name: &str,
) -> anyhow::Result<publish_subscribe::PortFactory<Svc, T, ()>> {
    let service_name = ServiceName::new(name).map_err(|e| ierr(name)(&e))?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(BUFFER)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| ierr(name)(&e))
}

fn bell_service(node: &Node<Svc>, name: &str) -> anyhow::Result<event::PortFactory<Svc>> {
    let service_name = ServiceName::new(name).map_err(|e| ierr(name)(&e))?;
    node.service_builder(&service_name)
        .event()
        .max_notifiers(MAX_PUBLISHERS * 2)
        .max_listeners(4)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| ierr(name)(&e))
}

/// The sending side of a handoff: a publisher and the doorbells of its receivers.
pub struct Outbox<T: Debug + ZeroCopySend + 'static> {
    _service: publish_subscribe::PortFactory<Svc, T, ()>,
    publisher: Publisher<Svc, T, ()>,
    bells: Vec<(event::PortFactory<Svc>, Notifier<Svc>)>,
    name: String,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Outbox<T> {
    /// Opens the service `name` for sending, ringing `bells` after each send.
    pub fn open(node: &Node<Svc>, name: &str, bells: &[String]) -> anyhow::Result<Self> {
        let service = pubsub::<T>(node, name)?;
        let publisher =
            service.publisher_builder().max_loaned_samples(2).create().map_err(|e| ierr(name)(&e))?;
        let bells = bells
            .iter()
            .map(|b| {
                let s = bell_service(node, b)?;
                let n = s.notifier_builder().create().map_err(|e| ierr(b)(&e))?;
                Ok((s, n))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Outbox { _service: service, publisher, bells, name: name.to_string() })
    }

    /// Sends `value` (loan in shared memory, write once, send) and rings the receivers'
    /// doorbells. Returns how many subscribers received it (0: nobody is connected).
    pub fn send(&self, value: T) -> anyhow::Result<usize> {
        let sample = self.publisher.loan_uninit().map_err(|e| ierr(&self.name)(&e))?;
        let n = sample.write_payload(value).send().map_err(|e| ierr(&self.name)(&e))?;
        for (_, bell) in &self.bells {
            bell.notify().map_err(|e| ierr(&self.name)(&e))?;
        }
        Ok(n)
    }
}

/// The receiving side of a handoff.
pub struct Inbox<T: Debug + ZeroCopySend + 'static> {
    _service: publish_subscribe::PortFactory<Svc, T, ()>,
    subscriber: Subscriber<Svc, T, ()>,
    name: String,
}

impl<T: Debug + ZeroCopySend + 'static> Inbox<T> {
    /// Opens the service `name` for receiving.
    pub fn open(node: &Node<Svc>, name: &str) -> anyhow::Result<Self> {
        let service = pubsub::<T>(node, name)?;
        let subscriber = service.subscriber_builder().create().map_err(|e| ierr(name)(&e))?;
        Ok(Inbox { _service: service, subscriber, name: name.to_string() })
    }

    /// Hands every waiting sample to `f` in place (no copy) and releases it; returns how many.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> anyhow::Result<usize> {
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().map_err(|e| ierr(&self.name)(&e))? {
            f(&sample);
            n += 1;
        }
        Ok(n)
    }
}

/// The doorbell a process sleeps on.
pub struct Doorbell {
    _service: event::PortFactory<Svc>,
    listener: Listener<Svc>,
    name: String,
}

impl Doorbell {
    /// Opens the doorbell `name` for listening.
    pub fn open(node: &Node<Svc>, name: &str) -> anyhow::Result<Self> {
        let service = bell_service(node, name)?;
        let listener = service.listener_builder().create().map_err(|e| ierr(name)(&e))?;
        Ok(Doorbell { _service: service, listener, name: name.to_string() })
    }

    /// Sleeps until the bell rings or `timeout` passes; returns whether it rang.
    pub fn wait(&self, timeout: Duration) -> anyhow::Result<bool> {
        let n = self.listener.timed_wait(|_| {}, timeout).map_err(|e| ierr(&self.name)(&e))?;
        Ok(n > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hugs_schemas::{JobTicket, TicketKind};

    #[test]
    fn a_ticket_crosses_shared_memory_and_rings_the_doorbell() {
        let names = Names::new(&format!("ipc-test-{}", std::process::id()));
        let a = node(&format!("ipc-test-a-{}", std::process::id())).expect("node a");
        let b = node(&format!("ipc-test-b-{}", std::process::id())).expect("node b");
        let bell = Doorbell::open(&b, &names.bell("sink")).expect("doorbell");
        let inbox: Inbox<JobTicket> = Inbox::open(&b, &names.tickets()).expect("inbox");
        let outbox: Outbox<JobTicket> =
            Outbox::open(&a, &names.tickets(), &[names.bell("sink")]).expect("outbox");
        assert!(!bell.wait(Duration::from_millis(1)).expect("wait"), "nothing sent yet");
        let mut t = JobTicket::new(TicketKind::Start, 7);
        t.set_job_id("job-000007").expect("id");
        t.set_scenes(&[3, 1, 4]).expect("scenes");
        assert_eq!(outbox.send(t).expect("send"), 1, "one subscriber reached");
        assert!(bell.wait(Duration::from_secs(1)).expect("wait"), "the doorbell rang");
        let mut got = Vec::new();
        inbox.drain(|x| got.push(*x)).expect("drain");
        assert_eq!(got, vec![t]);
        assert_eq!(inbox.drain(|_| {}).expect("drain"), 0);
    }
}
