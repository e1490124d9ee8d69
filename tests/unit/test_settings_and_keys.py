"""Settings from one place, the key space, and the Zenoh config built from them."""

import json

import pytest

from backend.config import BackendSettings
from services.bus import keys
from services.bus.config import zenoh_config
from services.config import ServiceSettings
from stack.settings import Settings, load_settings


def test_flags_override_environment_which_overrides_defaults(monkeypatch):
    assert Settings().http_port == 8600
    monkeypatch.setenv("PIEZOLAB_HTTP_PORT", "9100")
    monkeypatch.setenv("PIEZOLAB_ZENOH_CONNECT", "tcp/a:1, tcp/b:2")
    assert load_settings().http_port == 9100
    assert load_settings(http_port=9200, data_dir=None).http_port == 9200
    assert load_settings().zenoh_connect == ["tcp/a:1", "tcp/b:2"]


def test_bad_settings_name_the_field(monkeypatch):
    monkeypatch.setenv("PIEZOLAB_ZENOH_PORT", "70000")
    with pytest.raises(ValueError, match="zenoh_port"):
        load_settings()


def test_the_settings_have_what_the_services_and_the_backend_read():
    # services/ and backend/ name what they read as protocols; the stack's Settings is what they get
    settings = Settings()
    assert isinstance(settings, ServiceSettings) and isinstance(settings, BackendSettings)
    assert all(isinstance(extra, BackendSettings) for extra in settings.extra_stage_settings())


def test_unknown_setting_is_an_error():
    with pytest.raises(ValueError, match="http_prot"):
        Settings(http_prot=1)


def test_stage_keys_round_trip_and_refuse_bad_ids():
    key = keys.stage("xt1", keys.STAGE_INFO)
    assert key == "piezolab/stage/xt1/info"
    assert keys.stage_id_from_key(key) == "xt1"
    assert keys.all_stages(keys.STAGE_ALIVE) == "piezolab/stage/*/alive"
    for bad in ("a/b", "*", "x y", ""):
        with pytest.raises(ValueError):
            keys.stage(bad, keys.STAGE_INFO)


def _get(config, key):
    return json.loads(config.get_json(key)) if isinstance(config.get_json(key), str) else config.get_json(key)


def test_default_peer_config_stays_on_loopback_without_multicast(tmp_path):
    config = zenoh_config(Settings(zenoh_port=17001, data_dir=tmp_path))
    assert _get(config, "mode") == "peer"
    assert _get(config, "scouting/multicast/enabled") is False
    listen = _get(config, "listen/endpoints")
    assert listen and all(endpoint.startswith("tls/127.0.0.1:") for endpoint in listen)
    assert "tls/127.0.0.1:17001" in _get(config, "connect/endpoints")


def test_the_default_peer_config_is_mutual_tls_with_the_role_s_certificate_and_the_rules(tmp_path):
    config = zenoh_config(Settings(zenoh_port=17003, data_dir=tmp_path), role="stage")
    tls = _get(config, "transport/link/tls")
    assert tls["enable_mtls"] is True
    assert tls["listen_certificate"] == tls["connect_certificate"] == str(tmp_path / "bus-tls" / "stage.pem")
    assert tls["listen_private_key"] == tls["connect_private_key"] == str(tmp_path / "bus-tls" / "stage.key")
    acl = _get(config, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {subject["id"]: subject["cert_common_names"] for subject in acl["subjects"]}["stage"] == ["piezolab-stage"]
    # with the credentials only (the previous default) no link is TLS and no rule applies
    plain = zenoh_config(Settings(zenoh_port=17003, data_dir=tmp_path, bus_auth="usrpwd"), role="stage")
    assert all(endpoint.startswith("tcp/") for endpoint in _get(plain, "listen/endpoints"))
    assert not _get(plain, "access_control").get("enabled")


def test_client_mode_connects_to_the_router_and_listens_nowhere():
    config = zenoh_config(Settings(zenoh_mode="client", zenoh_connect=["tcp/10.0.0.5:7447"]))
    assert _get(config, "mode") == "client"
    assert _get(config, "connect/endpoints") == ["tcp/10.0.0.5:7447"]
    assert _get(config, "listen/endpoints") == []


def test_a_zenoh_config_file_adds_keys_and_settings_keep_the_endpoints(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ // comments are allowed in JSON5\n  transport: { link: { tx: { lease: 12345 } } } }')
    config = zenoh_config(Settings(zenoh_config=path, zenoh_port=17002, data_dir=tmp_path))
    assert _get(config, "transport/link/tx/lease") == 12345
    assert "tls/127.0.0.1:17002" in _get(config, "connect/endpoints")
