"""Errors and rejection reasons of the ASTERIX reader.

Bad bytes never raise out of the decoders: each defect is counted under one reason and
the bytes it spoils are skipped (a block, the rest of a block, one record or one value),
so that a good record is never lost and a node keeps running. ``AsterixError`` is raised
only for mistakes of the caller (a malformed sites file, an unreadable capture file, an
encoder asked to write a value its item cannot hold).

Reasons, from the outside in (``Rejects`` counts them):

datagram / file
    ``duplicate_datagram``  the same payload again within the de-duplication window (a
                            packet sent on two multicast channels, or repeated)
block framing
    ``truncated_block``     fewer than 3 bytes left, or a block length that overruns its
                            datagram (the rest of the datagram is skipped)
    ``bad_block_length``    a block length below 3 (the rest of the datagram is skipped)
    ``unknown_category``    a category the reader does not decode (the block is skipped)
record layout (the record and the rest of its block are skipped: its end is unknown)
    ``fspec_without_end``   the FSPEC's extension bits run to the end of the block
    ``undefined_item``      an FSPEC bit for an item the category's UAP does not define
    ``record_overruns_block``  the record's items need more bytes than the block has
    ``bad_explicit_length`` an explicit-length item of length 0
    ``empty_record``        an FSPEC announcing no item (e.g. zero padding after the records)
record contents (the record is skipped; the next one is read)
    ``no_time``             no time of day (CAT048 I140, CAT034 I030, CAT021 I071/I073)
    ``no_position``         a CAT048 record without I040 (no plot to report)
    ``no_detection``        a CAT048 record of report type 0 (a coasted track, no plot)
    ``time_out_of_range``   a time of day of 24 h or more
    ``time_jump``           a time far (``max_time_jump_s``) from the radar's recent ones
    ``unknown_radar``       a SAC/SIC with no site: not in the sites file and no CAT034
                            I120 position
    ``late_plot``           a plot older than a batch its radar already sent (it came more
                            than the reorder time late)
values (the record is kept without the value)
    ``flight_level_out_of_range``  I090 outside [-15, 1500] FL: altitude NaN
    ``flight_level_not_validated`` I090 with V or G set: altitude NaN
"""
from __future__ import annotations


class AsterixError(ValueError):
    """A caller's mistake (bad sites file, unreadable capture, unencodable value)."""


class SitesError(AsterixError):
    """A malformed or inconsistent sites YAML file."""


class CaptureError(AsterixError):
    """A file that is neither a raw ASTERIX block file nor a readable pcap capture."""


DATAGRAM_REASONS = ("duplicate_datagram",)
BLOCK_REASONS = ("truncated_block", "bad_block_length", "unknown_category")
LAYOUT_REASONS = ("fspec_without_end", "undefined_item", "record_overruns_block",
                  "bad_explicit_length", "empty_record")
RECORD_REASONS = ("no_time", "no_position", "no_detection", "time_out_of_range", "time_jump",
                  "unknown_radar", "late_plot")
VALUE_REASONS = ("flight_level_out_of_range", "flight_level_not_validated")
# what a rejected unit is: the keys counted as skipped records (value reasons keep the record)
RECORD_LEVEL = LAYOUT_REASONS + RECORD_REASONS


class Rejects(dict):
    """{reason: count}; ``add`` accumulates, ``records()`` sums the record-level reasons."""

    def add(self, reason: str, n: int = 1) -> None:
        if n:
            self[reason] = self.get(reason, 0) + int(n)

    def merge(self, other: dict) -> None:
        for k, v in other.items():
            self.add(k, v)

    def records(self) -> int:
        return sum(v for k, v in self.items() if k in RECORD_LEVEL)
