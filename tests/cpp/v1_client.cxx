// A client of the reference OpenIGTLink library (Debian's libopenigtlink-dev
// 1.11, header version 1 only): the strictest version-1 peer of the tests.
// It connects, polls CURRENT_STATUS and CURRENT_POSITION once, and for
// SECONDS prints one JSON line per message received: its type, device,
// header version, and whether the library unpacked its body with a good
// CRC; for a STATUS its code and error name, for a STRING its text. Given
// a COMMAND (TARGETING, say), it sends it once as the navigation does
// (STRING CMD_0001), after its polls.
//
// usage: v1_client PORT SECONDS [COMMAND]
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <string>

#include "igtlClientSocket.h"
#include "igtlMessageHeader.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static double now_s() {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

static void poll(igtl::ClientSocket::Pointer& socket, const char* name) {
  igtl::StringMessage::Pointer s = igtl::StringMessage::New();
  s->SetDeviceName(name);
  s->SetString("");
  s->Pack();
  socket->Send(s->GetPackPointer(), s->GetPackSize());
}

template <class M>
static bool unpack(igtl::ClientSocket::Pointer& socket, igtl::MessageHeader::Pointer& header,
                   typename M::Pointer& m) {
  m = M::New();
  m->SetMessageHeader(header);
  m->AllocatePack();
  if (socket->Receive(m->GetPackBodyPointer(), m->GetPackBodySize()) != (int)m->GetPackBodySize()) {
    return false;
  }
  return (m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY) != 0;
}

int main(int argc, char** argv) {
  if (argc != 3 && argc != 4) {
    std::fprintf(stderr, "usage: v1_client PORT SECONDS [COMMAND]\n");
    return 2;
  }
  int port = std::atoi(argv[1]);
  double seconds = std::atof(argv[2]);
  igtl::ClientSocket::Pointer socket = igtl::ClientSocket::New();
  if (socket->ConnectToServer("127.0.0.1", port) != 0) {
    std::fprintf(stderr, "cannot connect to port %d\n", port);
    return 1;
  }
  socket->SetReceiveTimeout(200);
  poll(socket, "CURRENT_STATUS");
  poll(socket, "CURRENT_POSITION");
  if (argc == 4) {
    igtl::StringMessage::Pointer c = igtl::StringMessage::New();
    c->SetDeviceName("CMD_0001");
    c->SetString(argv[3]);
    c->Pack();
    socket->Send(c->GetPackPointer(), c->GetPackSize());
  }
  double end = now_s() + seconds;
  while (now_s() < end) {
    igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
    header->InitPack();
    int r = socket->Receive(header->GetPackPointer(), header->GetPackSize());
    if (r <= 0) {
      continue;  // timed out (-1) or nothing yet: look at the clock
    }
    if (r != header->GetPackSize()) {
      std::fprintf(stderr, "short header (%d bytes)\n", r);
      return 1;
    }
    // The library has no accessor for it: the header's first two bytes,
    // big-endian.
    const unsigned char* raw = static_cast<const unsigned char*>(header->GetPackPointer());
    int version = (raw[0] << 8) | raw[1];
    header->Unpack();
    std::string type = header->GetDeviceType();
    std::string device = header->GetDeviceName();
    bool ok = false;
    std::string extra;
    if (type == "TRANSFORM") {
      igtl::TransformMessage::Pointer m;
      ok = unpack<igtl::TransformMessage>(socket, header, m);
    } else if (type == "STATUS") {
      igtl::StatusMessage::Pointer m;
      ok = unpack<igtl::StatusMessage>(socket, header, m);
      if (ok) {
        extra = ",\"code\":" + std::to_string(m->GetCode()) + ",\"error_name\":\"" +
                m->GetErrorName() + "\"";
      }
    } else if (type == "STRING") {
      igtl::StringMessage::Pointer m;
      ok = unpack<igtl::StringMessage>(socket, header, m);
      if (ok) {
        extra = std::string(",\"text\":\"") + m->GetString() + "\"";
      }
    } else {
      socket->Skip(header->GetBodySizeToRead(), 0);
      ok = true;
    }
    std::printf("{\"type\":\"%s\",\"device\":\"%s\",\"header_version\":%d,\"unpacked\":%s%s}\n",
                type.c_str(), device.c_str(), version, ok ? "true" : "false", extra.c_str());
    std::fflush(stdout);
  }
  socket->CloseSocket();
  return 0;
}
