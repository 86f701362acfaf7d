//! The reply cache: what makes a resent request safe (nothing runs twice).

use iceoryx2::identifiers::UniqueClientId;
use reblend_ipc::{Reply, Request};

/// A reply the daemon already sent, with the request it answered.
pub(super) struct Sent {
    request: Request,
    reply: Reply,
}

/// The last replies of each client, by (client port, request id): a client that resends a
/// request it got no answer to gets the first answer again, and nothing runs twice. A
/// reused id with another request is not a resend: it is refused, never answered from the
/// cache. Kept per client ([`PER_CLIENT`] each, for the [`CLIENTS`] seen last), so one busy
/// client cannot push another's replies out before that one's resend comes (500 ms later).
/// Status requests are not kept: answering one again is harmless.
pub(super) struct ReplyCache<K = UniqueClientId>(std::collections::VecDeque<(K, std::collections::VecDeque<Sent>)>);

impl<K> Default for ReplyCache<K> {
    fn default() -> Self {
        Self(std::collections::VecDeque::new())
    }
}

/// Replies kept per client (a client has at most 4 requests outstanding).
const PER_CLIENT: usize = 8;
/// Clients whose replies are kept (the ones seen last).
const CLIENTS: usize = 64;

pub(super) enum Cached<'a> {
    /// The same request again: its first answer.
    Resend(&'a Reply),
    /// The same id for a different request.
    Conflict,
}

/// Two requests are the same if they decode to the same command.
pub(super) fn same_request(a: &Request, b: &Request) -> bool {
    a.code == b.code && a.decode() == b.decode()
}

impl<K: PartialEq + Copy> ReplyCache<K> {
    pub(super) fn lookup(&self, client: K, req: &Request) -> Option<Cached<'_>> {
        if req.id == 0 {
            return None;
        }
        let (_, sent) = self.0.iter().find(|(c, _)| *c == client)?;
        let sent = sent.iter().rev().find(|s| s.request.id == req.id)?;
        Some(if same_request(&sent.request, req) { Cached::Resend(&sent.reply) } else { Cached::Conflict })
    }

    pub(super) fn insert(&mut self, client: K, request: Request, reply: Reply) {
        if request.id == 0 || request.code == reblend_ipc::CommandCode::Status as u32 {
            return;
        }
        let mut entry = match self.0.iter().position(|(c, _)| *c == client) {
            Some(i) => self.0.remove(i).expect("a found index"),
            None => (client, std::collections::VecDeque::with_capacity(PER_CLIENT)),
        };
        if entry.1.len() == PER_CLIENT {
            entry.1.pop_front();
        }
        entry.1.push_back(Sent { request, reply });
        self.0.push_back(entry); // the client seen last at the back
        if self.0.len() > CLIENTS {
            self.0.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reblend_ipc::{self as ipc, ReplyCode, Telemetry};

    #[test]
    fn each_clients_replies_are_kept_apart_and_a_reused_id_is_a_conflict() {
        let mut cache = ReplyCache::<u32>::default();
        let req = |code: ipc::CommandCode, id: u64| Request { id, ..Request::new(code) };
        let ok = |m: &str| Reply::new(ReplyCode::Ok, m, Telemetry::empty());
        cache.insert(1, req(ipc::CommandCode::Start, 7), ok("running"));
        // Another client's many requests do not push client 1's reply out.
        for id in 100..1000 {
            cache.insert(2, req(ipc::CommandCode::Reset, id), ok("ready"));
        }
        assert!(
            matches!(cache.lookup(1, &req(ipc::CommandCode::Start, 7)), Some(Cached::Resend(r)) if r.message.get() == Ok("running"))
        );
        assert!(matches!(cache.lookup(1, &req(ipc::CommandCode::Stop, 7)), Some(Cached::Conflict)));
        // The same id from another client is another request; id 0 and Status are not kept.
        assert!(cache.lookup(3, &req(ipc::CommandCode::Start, 7)).is_none());
        cache.insert(1, req(ipc::CommandCode::Status, 8), ok("status"));
        cache.insert(1, req(ipc::CommandCode::Start, 0), ok("running"));
        assert!(cache.lookup(1, &req(ipc::CommandCode::Status, 8)).is_none());
        assert!(cache.lookup(1, &req(ipc::CommandCode::Start, 0)).is_none());
    }
}
