"""The wheelchair's flash folder, as both machines name its files (standard library only).

The wheelchair writes these files into its emulated flash (``--state-dir``: :mod:`firmware_sim.flash`); the
dock reads the folder back as plain files (``neurehab report --from STATE_DIR``, :mod:`dock.report.sources`)
without importing the firmware. The names are declared here once, beside the link's other agreements
(:data:`rehab_link.IDENTITY_BLOB` and :data:`rehab_link.provision.TRUSTED_KEYS_BLOB` are the two blobs the dock
provisions into the same folder)."""

from __future__ import annotations

#: the image slots of the bootloader (A/B, as MCUboot's primary and secondary slots)
SLOT_ACTIVE = "slot-active.img"
SLOT_CANDIDATE = "slot-candidate.img"
#: every slot file matches this glob (a reader that wants "the images in the folder")
SLOT_GLOB = "slot-*.img"
#: the boot record, kept twice (a power cut during one write leaves the other whole)
BOOT_RECORD = "boot.json"
BOOT_RECORD_B = "boot-b.json"
BOOT_RECORDS = (BOOT_RECORD, BOOT_RECORD_B)
#: the telemetry log (one JSON record per line, appended in ``seq`` order) and its acknowledgement state
TELEMETRY_LOG = "telemetry.jsonl"
TELEMETRY_ACK = "telemetry.ack"
#: records the link could not send as they are (too large for any frame, no usable key), each kept as a JSON line
#: ``{"reason": ..., "record": ...}`` before the log that held it is acknowledged: set aside, never erased
TELEMETRY_ASIDE = "telemetry.aside.jsonl"
