"""Queueing an image for a wheelchair's next docking: the one path ``neurehab dock flash`` and the fine-tune
(:mod:`dock.finetune.device`) both take, so an image in the store always has its record, its actor when known,
and its flash job made the same way."""

from __future__ import annotations

import hashlib
from typing import NamedTuple, Protocol

from dock.station.store import Store


class ActorBytes(Protocol):
    """The torch actor an image was exported from, as the store keeps it (:class:`dock.train.run_folder.RunActor`
    is one): the run's config text, the actor's bytes, its critics' bytes if kept."""

    run_config: str
    weights: bytes
    critics: bytes | None


class Queued(NamedTuple):
    """A queued image: its SHA-256 (hex) and the flash job's id."""

    sha256: str
    job_id: int


def queue_image(store: Store, device_id: str, data: bytes, *, version: str, key_id: str, source: str = "",
                actor: ActorBytes | None = None, actor_source: str = "", parent_sha256: str | None = None) -> Queued:
    """Store the image ``data`` (already verified or built by the caller) with its ``version`` and signer's
    ``key_id``, its ``actor`` when given (``parent_sha256``: the image that actor was tuned from), and queue
    it for ``device_id``'s next docking (superseding any job still queued for it).
    :class:`~dock.station.store.StoreError` for an unknown device."""
    sha = hashlib.sha256(data).hexdigest()
    store.add_image(sha, data, version, key_id, source)
    if actor is not None:
        store.add_actor(sha, actor.run_config, actor.weights, parent_sha256=parent_sha256, source=actor_source,
                        critics=actor.critics)
    return Queued(sha, store.queue_flash(device_id, sha))
