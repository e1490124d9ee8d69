"""The signal-design panel as a browser sees it: a real viser server started by ``start_panels``,
read and driven over viser's websocket protocol, with a real run manager (real Zenoh session,
real SQLite store) behind it and no stage on the bus."""

import socket
import urllib.error
import urllib.request

import numpy as np
import pytest

from backend.panels import PanelPortInUse, start_panels
from viser_client import HeadlessViserClient
from backend.panels.signal_panel import LAUNCH_LABEL, STAGE_LABEL, TYPE_LABEL
from backend.runs.manager import RunManager
from backend.runs.store import RunStore
from services.bus.config import open_session
from stack.launch import free_port
from stack.settings import Settings


@pytest.fixture
def manager(tmp_path):
    settings = Settings(zenoh_port=free_port(), viser_port=free_port(), data_dir=tmp_path, stage_id="xtp")
    session = open_session(settings)
    store = RunStore(tmp_path / "runs.sqlite3")
    runs = RunManager(session, settings, store)
    try:
        yield settings, runs
    finally:
        runs.close()
        store.close()
        session.close()


@pytest.fixture
def panel(manager):
    settings, runs = manager
    panels = start_panels(settings, runs)
    client = HeadlessViserClient(panels.url)
    try:
        client.wait_for(lambda c: c.find(LAUNCH_LABEL), what="the launch button")
        yield panels, client
    finally:
        client.close()
        panels.close()


def _markdown(client, contains):
    return next((e["props"]["_markdown"] for e in client.elements("GuiMarkdownMessage")
                 if contains in e["props"]["_markdown"]), None)


def _preview(client):
    (plot,) = client.elements("GuiUplotMessage")
    return plot["props"]


def test_the_panels_serve_viser_on_the_configured_port_and_stop_on_close(manager):
    settings, runs = manager
    panels = start_panels(settings, runs)
    try:
        assert panels.url == f"http://127.0.0.1:{settings.viser_port}/" and panels.port == settings.viser_port
        with urllib.request.urlopen(panels.url, timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read().lower()
    finally:
        panels.close()
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(panels.url, timeout=5)


def test_a_taken_port_is_an_error_naming_the_setting(manager):
    settings, runs = manager
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", settings.viser_port))
        taken.listen()
        with pytest.raises(PanelPortInUse, match=f"viser_port = {settings.viser_port} is in use"):
            start_panels(settings, runs)


def test_the_panel_opens_on_the_degenerated_signal_with_its_controls_and_preview(panel):
    _, client = panel
    type_dropdown = client.gui[client.find(TYPE_LABEL)]
    assert type_dropdown["value"] == "degenerated"
    assert set(type_dropdown["props"]["options"]) >= {"degenerated", "swept_sine", "xt_validation", "xt_reference"}
    assert client.gui[client.find(STAGE_LABEL)]["value"] == "xtp"
    assert client.find("m_A (V/sample)", "GuiNumberMessage") and client.find("m_f (V)", "GuiNumberMessage")
    assert client.find("register_length (bits)", "GuiSliderMessage")
    preview = client.wait_for(lambda c: "700 samples" in (_preview(c)["title"] or "") and _preview(c), what="preview")
    t, values = preview["data"]
    assert len(t) == len(values) == 700
    assert np.all(np.diff(values[::10]) > 0)  # the degenerated ramp rises
    assert client.gui[client.find(LAUNCH_LABEL)]["props"]["disabled"] is False
    assert "`degenerate` record" in _markdown(client, "Launch")


def test_a_bad_value_shows_the_field_and_its_limit_and_disables_launch(panel):
    _, client = panel
    client.set_value(client.find("m_A (V/sample)"), 0.004)  # below 2·m_f = 0.006
    message = client.wait_for(lambda c: _markdown(c, "Invalid signal"), what="a validation message")
    assert "**m_A**" in message and "must exceed 2·m_f = 0.006" in message
    client.wait_for(lambda c: c.gui[c.find(LAUNCH_LABEL)]["props"]["disabled"] is True, what="launch disabled")
    client.set_value(client.find("m_A (V/sample)"), 0.012)  # 700 samples: the ramp ends at 8.4 V, in range
    client.wait_for(lambda c: _markdown(c, "Valid.") and not c.gui[c.find(LAUNCH_LABEL)]["props"]["disabled"],
                    what="valid again")


def test_a_sample_out_of_the_stage_range_names_the_parameter_behind_it(panel):
    _, client = panel
    client.set_value(client.find(TYPE_LABEL), "sine")
    client.wait_for(lambda c: c.find("amplitude (V)"), what="the sine's controls")
    client.set_value(client.find("amplitude (V)"), 9.0)  # offset 2 V + 9 V leaves the 10 V range
    message = client.wait_for(lambda c: _markdown(c, "Invalid signal"), what="a range error")
    assert "**amplitude**" in message and "10" in message


def test_choosing_a_reference_rebuilds_the_controls_and_says_a_tracking_run_is_queued(panel):
    _, client = panel
    client.set_value(client.find(TYPE_LABEL), "xt_reference")
    client.wait_for(lambda c: c.find("amplitude_um (µm)") and not c.find("m_A (V/sample)"), what="reference controls")
    assert client.wait_for(lambda c: _markdown(c, "*tracking* run"), what="the launch note")
    preview = client.wait_for(lambda c: "5000 samples" in (_preview(c)["title"] or "") and _preview(c), what="preview")
    assert preview["series"][1]["label"] == "reference (µm)"


def test_launch_without_the_stage_on_the_bus_shows_the_managers_error_naming_the_field(panel):
    panels, client = panel
    client.click(client.find(LAUNCH_LABEL))
    status = client.wait_for(lambda c: _markdown(c, "Not launched"), what="the launch status")
    assert "422 validation_error" in status and "**stage**" in status and "'xtp'" in status
    assert panels.signal_panel._runs.list() == []


@pytest.mark.parametrize("page, named", [
    ({"origin": "http://evil.example"}, "'http://evil.example'"),  # another site's page, a script in it
    ({"host": "attacker.example", "origin": None}, "'attacker.example:"),  # a DNS-rebound name for loopback
])
def test_a_launch_from_a_page_that_is_not_the_panels_is_refused_before_the_manager(manager, page, named):
    """The same click as above, from a connection whose handshake is a foreign page's: refused by
    the launch guard (backend/panels/launch_guard.py), so the manager never sees it (above, the
    panels' own page reaches the manager, which refuses for want of the stage)."""
    settings, runs = manager
    panels = start_panels(settings, runs)
    if page.get("host"):
        page = {**page, "origin": f"http://{page['host']}:{settings.viser_port}"}  # its own page, rebound
    client = HeadlessViserClient(panels.url, **page)
    try:
        client.click(client.wait_for(lambda c: c.find(LAUNCH_LABEL), what="the launch button"))
        status = client.wait_for(lambda c: _markdown(c, "Nothing launched"), what="the refusal")
        assert named in status, status
        assert _markdown(client, "Not launched") is None  # the manager was never asked
        assert runs.list() == []
    finally:
        client.close()
        panels.close()


def test_tracking_without_an_identified_model_is_refused_saying_what_to_do(panel):
    _, client = panel
    client.set_value(client.find(TYPE_LABEL), "xt_reference")
    client.wait_for(lambda c: _markdown(c, "*tracking* run"), what="the tracking note")
    client.click(client.find(LAUNCH_LABEL))
    status = client.wait_for(lambda c: _markdown(c, "Not launched"), what="the refusal")
    assert "no sandwich model identified on stage 'xtp'" in status


def test_a_run_on_another_stage_adds_that_stage_to_the_choice(panel):
    panels, client = panel
    panels.signal_panel.handle_event({"type": "state", "run": {"id": "run-1", "stage": "xt7", "status": "queued"}})
    options = client.wait_for(lambda c: "xt7" in c.gui[c.find(STAGE_LABEL)]["props"]["options"]
                              and c.gui[c.find(STAGE_LABEL)]["props"]["options"], what="the new stage")
    assert list(options) == ["xtp", "xt7"]


def test_with_a_token_required_the_panel_designs_but_does_not_launch(manager):
    # api_auth = "token" asks for the token as listening beyond loopback does (tests bind to 127.0.0.1 only)
    settings, runs = manager
    open_settings = settings.model_copy(update={"api_auth": "token", "viser_port": free_port()})
    panels = start_panels(open_settings, runs)
    client = HeadlessViserClient(f"http://127.0.0.1:{panels.port}")
    try:
        launch = client.wait_for(lambda c: c.find(LAUNCH_LABEL), what="the launch button")
        client.wait_for(lambda c: "700 samples" in (_preview(c)["title"] or ""), what="a preview")
        assert client.gui[launch]["props"]["disabled"] is True
        client.click(launch)  # a client that ignores the disabled state is refused too
        assert "no login" in client.wait_for(lambda c: _markdown(c, "Nothing launched"), what="the refusal")
        assert runs.list() == []
    finally:
        client.close()
        panels.close()
