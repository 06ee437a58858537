"""TLS contexts for the servers and the clients, from the standard library's ``ssl``.

The server's: TLS 1.2 at least, the certificate chain and key from PEM files
(``[server] tls_cert`` / ``tls_key``). A client's: the certificate must be
valid for the host name it connects to and signed by a trusted CA: the
system's, or one CA file (``--ca``; for a self-signed certificate, the
certificate itself).
"""

from __future__ import annotations

import ssl

from halfstep.errors import ConfigError, HalfstepError


def server_context(cert: str, key: str) -> ssl.SSLContext:
    """The context ``serve`` listens with; ``ConfigError`` if the files do not do."""
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(cert, key)
    except FileNotFoundError as error:
        raise ConfigError(f"TLS: cannot read {error.filename}: no such file") from None
    except OSError as error:
        raise ConfigError(f"TLS: cannot read {cert} or {key}: {error.strerror or error}") from None
    except ssl.SSLError as error:
        raise ConfigError(
            f"TLS: {cert} and {key} are not a PEM certificate and its private key "
            f"({error.reason or error})"
        ) from None
    return context


def client_context(ca_file: str | None = None) -> ssl.SSLContext:
    """A client's context: the system's CAs, or only ``ca_file``'s."""
    try:
        context = ssl.create_default_context(cafile=ca_file)
    except FileNotFoundError:
        raise HalfstepError(f"--ca: cannot read {ca_file}: no such file") from None
    except OSError as error:
        raise HalfstepError(f"--ca: cannot read {ca_file}: {error.strerror or error}") from None
    except ssl.SSLError as error:
        raise HalfstepError(
            f"--ca: {ca_file} holds no PEM certificate ({error.reason or error})"
        ) from None
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    return context


def describe_ssl_error(error: ssl.SSLError | ssl.CertificateError) -> str:
    """A TLS failure in a few words, with what to do about an untrusted certificate."""
    if isinstance(error, ssl.SSLCertVerificationError):
        reason = error.verify_message or error.reason or str(error)
        return (
            f"the server's certificate is not trusted ({reason}); for a self-signed one "
            "pass it with --ca FILE"
        )
    return f"TLS failed ({error.reason or error}); is the server using TLS?"
