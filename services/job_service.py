"""What the ident and control services share: a job queue on the bus.

A :class:`JobService` owns its key space ``piezolab/<role>/<id>/…``, a liveliness token
``alive``, a publisher of job changes on ``<jobs>/events``, the standard job queries
``<jobs>/status``, ``<jobs>/list`` and ``<jobs>/cancel``, and whatever other handlers the
subclass adds. Subclasses implement :meth:`run_job`.
"""

from __future__ import annotations

import json
from typing import Any, Callable

import zenoh
from pydantic import BaseModel, ConfigDict

from services.bus import keys, rpc
from services.jobs import Job, JobQueue
from services.presence import refuse_if_present


class JobRef(BaseModel):
    """``{"job": id}``: the body of the status and cancel queries."""

    model_config = ConfigDict(extra="forbid")
    job: str


class JobService:
    role = ""
    jobs_topic = "jobs"

    def __init__(self, session: zenoh.Session, service_id: str) -> None:
        self.session = session
        self.service_id = keys.check_id(service_id)
        refuse_if_present(session, self.key("alive"), f"{self.role} service {service_id!r}")
        self._events = session.declare_publisher(self.key(f"{self.jobs_topic}/events"))
        self.queue = JobQueue(self.run_job, on_change=self._publish, lane=self.lane)
        self._served: list = []

    def key(self, topic: str) -> str:
        return keys.service(self.role, self.service_id, topic)

    def serve(self, handlers: dict[str, Callable[[zenoh.Query], Any]]) -> None:
        """Serve ``handlers`` plus the standard job queries, then announce the service."""
        jobs = self.jobs_topic
        handlers = {
            **handlers,
            f"{jobs}/status": lambda query: self.job(query).public(),
            f"{jobs}/list": lambda query: {"data": [job.public() for job in self.queue.jobs()]},
            f"{jobs}/cancel": lambda query: self.queue.cancel(self.job(query).id).public(),
        }
        self._served = [rpc.serve(self.session, self.key(topic), handler) for topic, handler in handlers.items()]
        self._token = self.session.liveliness().declare_token(self.key("alive"))

    def run_job(self, job: Job, progress: Callable[[float, str], None]) -> dict[str, Any]:
        raise NotImplementedError

    def lane(self, spec: dict[str, Any]) -> str:
        """Jobs of one lane run one at a time, in order; lanes run in parallel (default: one lane)."""
        return ""

    def job(self, query: zenoh.Query) -> Job:
        return self.find(rpc.parse(query, JobRef).job)

    def find(self, job_id: str) -> Job:
        try:
            return self.queue.get(job_id)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="job") from None

    def close(self) -> None:
        # The token first: a stage running one of our jobs under a lease that follows it stops
        # and goes safe at once, rather than after the queue has wound down.
        self._token.undeclare()
        self.queue.stop()
        for queryable, _ in self._served:
            queryable.undeclare()
        self._events.undeclare()

    def _publish(self, job: Job) -> None:
        self._events.put(json.dumps({key: value for key, value in job.public().items() if key != "result"}))
