"""Output files in the layout `scripts/report` and the tests read (PROTOCOL.md §6)."""

import csv
import json


class ProbeWriter:
    """`probes.csv`: header `time,<names>`, one row per accepted step, flushed per row."""

    def __init__(self, path, names):
        self.file = open(path, "w", newline="", buffering=1)
        self.writer = csv.writer(self.file, lineterminator="\n")
        self.writer.writerow(["time", *names])

    def row(self, time, values):
        self.writer.writerow([f"{time:.9e}", *(f"{v:.9e}" for v in values)])

    def close(self):
        if not self.file.closed:
            self.file.close()


def write_json(path, values):
    with open(path, "w") as f:
        json.dump(values, f, indent=2)
        f.write("\n")
