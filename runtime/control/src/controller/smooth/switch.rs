//! Algorithm 2's switching, one sample at a time: the plan solved ahead is taken over at
//! its due sample, and the next request goes out then, due m samples on. The one place of
//! it: [`crate::controller::Controller::step`] runs it with the solve on the same thread, the real-time
//! scheduler ([`crate::scheduler`]) with the solve on a worker thread.

use crate::controller::ahead::AheadJob;

/// The pipeline of jobs between a controller and its solver: the spare job, the due
/// sample of the one at the solver, the answer back (early) and the first sample at which
/// the next may go. `J` is the job ([`super::Job`] for the smooth controller), `A` what the
/// solver hands back (the job, or the scheduler's job with its timing).
#[derive(Debug)]
pub struct Switch<J, A> {
    spare: Option<J>,
    answered: Option<A>,
    in_flight: Option<usize>,
    next_request: usize,
}

impl<J: AheadJob, A> Switch<J, A> {
    /// A pipeline with one job of horizon `n` (none for `n` = 0: a loop without jobs).
    pub fn new(n: usize) -> Self {
        Switch {
            spare: (n > 0).then(|| J::new(n)),
            answered: None,
            in_flight: None,
            next_request: 0,
        }
    }

    /// The answer back for a due sample ≤ `k` (`due_of` reads its due sample), if any.
    pub fn due(&mut self, k: usize, due_of: impl Fn(&A) -> usize) -> Option<A> {
        self.answered.take_if(|a| due_of(a) <= k)
    }

    /// The job to prepare and send at sample `k`, due at the returned sample k + m: when
    /// none is at the solver or back waiting, and `k` is at or past the last request's
    /// due sample.
    pub fn request(&mut self, k: usize, m: usize) -> Option<(J, usize)> {
        if self.in_flight.is_some() || self.answered.is_some() || k < self.next_request {
            return None;
        }
        let job = self.spare.take()?;
        let due = k + m;
        self.in_flight = Some(due);
        self.next_request = due;
        Some((job, due))
    }

    /// The solver's answer to the job in flight.
    pub fn answer(&mut self, a: A) {
        self.in_flight = None;
        self.answered = Some(a);
    }

    /// A job whose answer has been taken over, for the next request.
    pub fn recycle(&mut self, job: J) {
        self.spare = Some(job);
    }

    /// The due sample of the job at the solver (moved on by the scheduler at each miss).
    pub fn in_flight(&mut self) -> Option<&mut usize> {
        self.in_flight.as_mut()
    }
}
