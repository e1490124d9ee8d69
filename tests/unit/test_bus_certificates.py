"""The stack's own role certificates for its peer-mode bus (services/bus/certs.py)."""

from concurrent.futures import ThreadPoolExecutor

import pytest
from cryptography import x509

from services.bus.auth import ROLES, user_of
from services.bus.certs import CERTS_DIR, common_name, role_certificate
from stack.settings import Settings


def test_each_role_gets_its_own_certificate_signed_by_the_stack_s_ca(tmp_path):
    settings = Settings(data_dir=tmp_path)
    files = {role: role_certificate(settings, role) for role in ROLES}
    ca = x509.load_pem_x509_certificate(files["stage"].ca.read_bytes())
    for role, each in files.items():
        assert common_name(each.certificate) == user_of(role)
        certificate = x509.load_pem_x509_certificate(each.certificate.read_bytes())
        certificate.verify_directly_issued_by(ca)  # raises when another key signed it
        assert each.key.stat().st_mode & 0o777 == 0o600
    assert len({x509.load_pem_x509_certificate(each.certificate.read_bytes()).public_key().public_numbers()
                 for each in files.values()}) == len(ROLES)
    assert (tmp_path / CERTS_DIR).stat().st_mode & 0o777 == 0o700


def test_the_ca_s_private_key_is_never_written(tmp_path):
    role_certificate(Settings(data_dir=tmp_path), "tool")
    keys = sorted(path.name for path in (tmp_path / CERTS_DIR).iterdir() if path.suffix == ".key")
    assert keys == sorted(f"{role}.key" for role in ROLES)
    assert not [path for path in tmp_path.iterdir() if path.name.startswith(".")]  # no staging left


def test_processes_starting_together_agree_on_one_ca(tmp_path):
    settings = Settings(data_dir=tmp_path)
    with ThreadPoolExecutor(6) as pool:
        cas = list(pool.map(lambda role: role_certificate(settings, role).ca.read_bytes(), [*ROLES, "stage"]))
    assert len(set(cas)) == 1
    assert not [path for path in tmp_path.iterdir() if path.name.startswith(".")]


def test_an_unknown_role_or_a_missing_file_is_named(tmp_path):
    settings = Settings(data_dir=tmp_path)
    with pytest.raises(ValueError, match="role 'admin'"):
        role_certificate(settings, "admin")
    (role_certificate(settings, "ident").key).unlink()
    with pytest.raises(ValueError, match="ident.key for the ident role"):
        role_certificate(settings, "ident")
