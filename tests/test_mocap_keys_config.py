"""Key expressions and zenoh configuration: validation, defaults, and the built zenoh.Config."""

import argparse
import json

import pytest

from mocap_bridge import zenoh_config
from slung_wire import keys
from mocap_bridge.zenoh_config import DEFAULT_ENDPOINT, ZenohSettings


def test_keys_under_prefix():
    assert keys.frame_key() == "slung/mocap/frame"
    assert keys.frame_key("lab/quad2") == "lab/quad2/mocap/frame"
    assert keys.status_key("lab") == "lab/mocap/status"


@pytest.mark.parametrize("prefix", ["", "/slung", "slung/", "a//b", "a*", "a/$b", "x?", "#", "a b"])
def test_bad_prefixes_rejected(prefix):
    with pytest.raises(ValueError, match="prefix"):
        keys.frame_key(prefix)


def _args(argv):
    p = argparse.ArgumentParser()
    zenoh_config.add_arguments(p)
    return p.parse_args(argv)


def test_defaults_meet_on_loopback_without_multicast():
    bridge = zenoh_config.settings_from_args(_args([]), default_role="listen")
    app = zenoh_config.settings_from_args(_args([]), default_role="connect")
    assert bridge.listen == (DEFAULT_ENDPOINT,) and bridge.connect == ()
    assert app.connect == (DEFAULT_ENDPOINT,) and app.listen == ()
    assert not bridge.multicast_scouting and not app.multicast_scouting
    conf = bridge.to_config()
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == [DEFAULT_ENDPOINT]
    assert json.loads(conf.get_json("connect/endpoints")) == []
    assert json.loads(conf.get_json("mode")) == "peer"


def test_flags_and_file(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } }, '
                 'connect: { endpoints: ["tcp/10.0.0.1:7447"] } }')
    s = zenoh_config.settings_from_args(_args(["--zenoh-config", str(f), "--listen", "tcp/127.0.0.1:9999"]),
                                        default_role="listen")
    conf = s.to_config()
    # The file keeps its endpoints; flags add theirs; multicast stays off unless asked for.
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9999"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    s2 = zenoh_config.settings_from_args(_args(["--connect", "tcp/127.0.0.1:1", "--multicast-scouting"]),
                                         default_role="listen")
    assert s2.listen == () and json.loads(s2.to_config().get_json("scouting/multicast/enabled")) is True


@pytest.mark.parametrize("kwargs, field", [
    (dict(mode="router"), "mode"),
    (dict(connect=("127.0.0.1:7447",)), "connect"),
    (dict(listen="tcp/127.0.0.1:1"), "listen"),
    (dict(config_file="/nonexistent/z.json5"), "config_file"),
    (dict(mode="client"), "connect"),
])
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ZenohSettings(**kwargs)
