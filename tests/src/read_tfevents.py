"""Reads the TensorBoard event files of a directory with TensorBoard's own readers and prints them as JSON.

    python3 read_tfevents.py DIR

Each file is read record by record with TensorBoard's TFRecord reader, which checks both CRCs of every record
and raises on a bad or truncated one (the loaders behind TensorBoard's UI stop silently there instead). Then
the directory is loaded as TensorBoard loads a run, by EventAccumulator, restart purging included.
Prints {"files": [{"name", "records", "file_version", "session_starts"}], "file_version",
"scalars": {tag: [[step, value, wall_time], ...]}}. Exit status 3 when the tensorboard package is missing.
"""

import json
import os
import sys

try:
    from tensorboard.backend.event_processing import event_accumulator
    from tensorboard.compat.proto import event_pb2
    from tensorboard.compat.tensorflow_stub import errors, pywrap_tensorflow
except ImportError as e:
    print(f"the tensorboard Python package is missing ({e}): pip install tensorboard", file=sys.stderr)
    sys.exit(3)


def strict_records(path):
    reader = pywrap_tensorflow.PyRecordReader_New(path)
    records = []
    while True:
        try:
            reader.GetNext()
        except errors.OutOfRangeError:
            return records
        records.append(event_pb2.Event.FromString(reader.record()))


def main(directory):
    files = []
    for name in sorted(os.listdir(directory)):
        if not name.startswith("events.out.tfevents."):
            continue
        events = strict_records(os.path.join(directory, name))
        files.append({
            "name": name,
            "records": len(events),
            "file_version": events[0].file_version if events else None,
            "session_starts": [
                e.step for e in events
                if e.HasField("session_log") and e.session_log.status == event_pb2.SessionLog.START
            ],
        })
    acc = event_accumulator.EventAccumulator(directory, size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    scalars = {
        tag: [[s.step, s.value, s.wall_time] for s in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]
    }
    json.dump({"files": files, "file_version": acc.file_version, "scalars": scalars}, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
