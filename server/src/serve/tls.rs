//! Optional TLS for `tandem serve` (`--tls-cert`, `--tls-key`): rustls
//! with the ring provider, TLS 1.2 and 1.3, HTTP/1.1 by ALPN (the
//! websocket upgrade needs it), certificates and key from PEM files (a
//! chain, leaf first; a PKCS#8, PKCS#1 or SEC1 key). With it, the
//! operator token and every frame are encrypted on the lab's network, and
//! the UI is `https://`, its websocket `wss://`.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::ServerConfig;

/// The acceptor for a certificate chain and its key, both PEM.
pub fn acceptor(cert: &Path, key: &Path) -> Result<TlsAcceptor> {
    let chain = CertificateDer::pem_file_iter(cert)
        .with_context(|| format!("cannot read the TLS certificate {}", cert.display()))?
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("{}: not a PEM certificate chain", cert.display()))?;
    if chain.is_empty() {
        bail!("{}: no certificate in it (PEM, `-----BEGIN CERTIFICATE-----`)", cert.display());
    }
    let key = PrivateKeyDer::from_pem_file(key)
        .with_context(|| format!("{}: not a PEM private key (PKCS#8, PKCS#1 or SEC1)", key.display()))?;
    // ring: pure Rust and assembly, quick to build everywhere Tandem
    // builds. rustls 0.23.48 deprecates it for lacking post-quantum key
    // exchange (aws-lc-rs has it, at the price of a C build).
    #[allow(deprecated)]
    let provider = Arc::new(tokio_rustls::rustls::crypto::ring::default_provider());
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS versions")?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .context("the TLS certificate and key do not go together")?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}
