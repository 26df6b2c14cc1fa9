"""The fork server's preparation before it forks (its forks are tested with real nodes in
test/system: test_distributed.py, test_faults.py)."""

from __future__ import annotations

import json
import subprocess
import sys

from zo_msgs_py import topics

CODE = """
import importlib, json
from zo_field.launch import forkserver
from zo_msgs_py import convert, topics
for m in forkserver.NODE_MODULES:
    importlib.import_module(m)
from geometry_msgs.msg import PointStamped
from rcl_interfaces.srv import GetParameters
def state():
    return [PointStamped.__class__._TYPE_SUPPORT is None,
            GetParameters.__class__._TYPE_SUPPORT is None,
            sorted(t for t in topics.TOPIC_TYPES if t in convert.TYPESTORE.cache)]
before = state()
first = forkserver.load_message_support()
after = state()
print(json.dumps([before, first, after, forkserver.load_message_support()]))
"""


def test_the_server_loads_every_type_support_and_codec_before_it_forks() -> None:
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                         timeout=120, check=True)
    before, first, after, again = json.loads(out.stdout.strip().splitlines()[-1])
    assert before[:2] == [True, True]  # imported, not loaded: a node would load them
    assert first > 20 and again == 0  # loaded once, all of them
    assert after == [False, False, sorted(topics.TOPIC_TYPES)]
