package main

// A MongoDB wire-protocol proxy that runs write commands on one collection one
// at a time.
//
// FerretDB 1.24 applies update/findAndModify as "read the document, change it
// in Go, write it back" with no lock in between, so two clients updating the
// same document concurrently lose updates, and two upserts of one new key can
// both insert. Holding a per-collection lock from a write request until its
// reply restores MongoDB's single-document atomicity. Data writes (insert,
// update, delete, findAndModify) lock their collection only, because FerretDB
// scans a collection for every filtered update: a slow replace in one
// collection (tens of ms) must not hold up a result insert into another.
// Everything else that writes (creating collections and indexes, drops) runs
// alone: run beside data writes, FerretDB's SQLite backend stalls them for its
// whole busy timeout (10 s). Reads are not locked.

import (
	"bufio"
	"context"
	"encoding/binary"
	"errors"
	"fmt"
	"io"
	"log/slog"
	"net"
	"strings"
	"sync"
	"sync/atomic"
	"time"

	"golang.org/x/sync/semaphore"
)

const (
	opReply      = 1
	opCompressed = 2012
	opMsg        = 2013

	msgFlagMoreToCome = 1 << 1
	headerLen         = 16
	// MongoDB's maxMessageSizeBytes is 48 MB; a bigger length is a broken stream.
	maxWireMessage = 48_000_000 + headerLen
)

// Lower-case OP_MSG command names that write: data writes lock their
// collection, schema writes lock everything.
var (
	dataWrites   = map[string]bool{"insert": true, "update": true, "delete": true, "findandmodify": true}
	schemaWrites = map[string]bool{
		"create": true, "createindexes": true, "drop": true, "dropdatabase": true,
		"dropindexes": true, "renamecollection": true, "collmod": true, "bulkwrite": true,
	}
)

type wireMessage struct {
	raw        []byte // header and body, as read
	requestID  int32
	responseTo int32
	opCode     int32
}

func readWireMessage(r *bufio.Reader) (*wireMessage, error) {
	var hdr [headerLen]byte
	if _, err := io.ReadFull(r, hdr[:]); err != nil {
		return nil, err
	}
	n := int(int32(binary.LittleEndian.Uint32(hdr[0:4])))
	if n < headerLen || n > maxWireMessage {
		return nil, fmt.Errorf("invalid wire message length %d", n)
	}
	raw := make([]byte, n)
	copy(raw, hdr[:])
	if _, err := io.ReadFull(r, raw[headerLen:]); err != nil {
		return nil, err
	}
	return &wireMessage{
		raw:        raw,
		requestID:  int32(binary.LittleEndian.Uint32(hdr[4:8])),
		responseTo: int32(binary.LittleEndian.Uint32(hdr[8:12])),
		opCode:     int32(binary.LittleEndian.Uint32(hdr[12:16])),
	}, nil
}

// msgFlags returns the OP_MSG flag bits (0 for other op codes).
func (m *wireMessage) msgFlags() uint32 {
	if m.opCode != opMsg || len(m.raw) < headerLen+4 {
		return 0
	}
	return binary.LittleEndian.Uint32(m.raw[headerLen : headerLen+4])
}

// command returns the first key of the OP_MSG body section and, when its value
// is a string, that value: the collection a command such as insert or update
// works on. Both are "" when the message has no readable body.
func (m *wireMessage) command() (name, collection string) {
	if m.opCode != opMsg {
		return "", ""
	}
	b := m.raw[headerLen+4:]
	for len(b) > 0 {
		kind := b[0]
		b = b[1:]
		if len(b) < 4 {
			return "", ""
		}
		size := int(int32(binary.LittleEndian.Uint32(b[0:4])))
		if size < 5 || size > len(b) {
			return "", ""
		}
		if kind == 0 { // body document: int32 size, then elements (type byte, cstring name, value)
			doc := b[4:size]
			if len(doc) < 2 || doc[0] == 0 {
				return "", ""
			}
			typ, rest := doc[0], doc[1:]
			end := indexByte(rest, 0)
			if end < 0 {
				return "", ""
			}
			name, rest = string(rest[:end]), rest[end+1:]
			if typ == 0x02 && len(rest) >= 4 { // string: int32 length (with the NUL), bytes
				n := int(int32(binary.LittleEndian.Uint32(rest[0:4])))
				if n >= 1 && 4+n <= len(rest) {
					collection = string(rest[4 : 4+n-1])
				}
			}
			return name, collection
		}
		b = b[size:] // kind 1: document sequence, size covers itself
	}
	return "", ""
}

func indexByte(b []byte, c byte) int {
	for i, x := range b {
		if x == c {
			return i
		}
	}
	return -1
}

// lockKey tells which write lock the request must run under: "" for none
// (a read), the collection for a data write, exclusiveLock for anything else
// that writes or cannot be seen (a compressed message).
func (m *wireMessage) lockKey() string {
	switch m.opCode {
	case opMsg:
		name, collection := m.command()
		name = strings.ToLower(name)
		switch {
		case dataWrites[name] && collection != "":
			return collection
		case dataWrites[name] || schemaWrites[name]:
			return exclusiveLock
		}
		return ""
	case opCompressed:
		return exclusiveLock
	default:
		return "" // OP_QUERY handshakes and legacy reads
	}
}

// exclusiveLock is the lock key of writes that run with no other write.
const exclusiveLock = "\x00all"

// wireProxy accepts clients on a TCP listener and relays each connection to
// a fresh upstream connection made by dial.
type wireProxy struct {
	dial   func() (net.Conn, error)
	logger *slog.Logger

	inFlight atomic.Int64 // requests waiting for their reply

	// Write locks, held from a write request to its reply: every data write
	// holds one unit of schema and its collection's lock; other writes hold all
	// of schema. Semaphores, not mutexes, so that a request waiting for a lock
	// gives up when its connection goes away.
	schema *semaphore.Weighted
	mu     sync.Mutex
	locks  map[string]*semaphore.Weighted // per collection
	conns  map[*proxyConn]struct{}
	wg     sync.WaitGroup
}

// schemaUnits is what a schema write takes of the schema semaphore: more data
// writes than can ever run at once, each holding one unit.
const schemaUnits = 1 << 30

func newWireProxy(dial func() (net.Conn, error), logger *slog.Logger) *wireProxy {
	return &wireProxy{
		dial:   dial,
		logger: logger,
		schema: semaphore.NewWeighted(schemaUnits),
		locks:  map[string]*semaphore.Weighted{},
		conns:  map[*proxyConn]struct{}{},
	}
}

type proxyConn struct {
	client, upstream net.Conn
	ctx              context.Context // done when the pair is torn down
	pending          atomic.Int64    // requests of this connection awaiting reply

	mu sync.Mutex
	// The write locks this connection holds, by the request they were taken for.
	// One entry per request, not one slot per connection: a client may send its
	// next write (to another collection) before the reply to the last has been
	// relayed, and a single slot then lost the first release, leaving that
	// collection locked for good.
	held map[int32]func()
}

func (pc *proxyConn) hold(requestID int32, release func()) {
	pc.mu.Lock()
	defer pc.mu.Unlock()
	if old, ok := pc.held[requestID]; ok { // a client reusing a request id
		old()
	}
	pc.held[requestID] = release
}

// releaseFor frees the locks taken for the request a reply answers, if any.
func (pc *proxyConn) releaseFor(requestID int32) {
	pc.mu.Lock()
	release, ok := pc.held[requestID]
	delete(pc.held, requestID)
	pc.mu.Unlock()
	if ok {
		release()
	}
}

func (pc *proxyConn) releaseAll() {
	pc.mu.Lock()
	held := pc.held
	pc.held = map[int32]func(){}
	pc.mu.Unlock()
	for _, release := range held {
		release()
	}
}

// serve runs until l is closed.
func (p *wireProxy) serve(l net.Listener) {
	for {
		c, err := l.Accept()
		if err != nil {
			if errors.Is(err, net.ErrClosed) {
				return
			}
			p.logger.Warn("accept failed", slog.String("error", err.Error()))
			time.Sleep(50 * time.Millisecond)
			continue
		}
		p.wg.Add(1)
		go func() {
			defer p.wg.Done()
			p.handle(c)
		}()
	}
}

func (p *wireProxy) handle(client net.Conn) {
	upstream, err := p.dial()
	if err != nil {
		p.logger.Warn("FerretDB worker not reachable; dropping client", slog.String("error", err.Error()))
		client.Close()
		return
	}
	ctx, cancel := context.WithCancel(context.Background())
	pc := &proxyConn{client: client, upstream: upstream, ctx: ctx, held: map[int32]func(){}}
	p.mu.Lock()
	p.conns[pc] = struct{}{}
	p.mu.Unlock()

	done := make(chan struct{}, 2)
	go func() { p.clientToUpstream(pc); done <- struct{}{} }()
	go func() { p.upstreamToClient(pc); done <- struct{}{} }()
	<-done
	// either side failing ends the pair, and any wait for a lock
	cancel()
	client.Close()
	upstream.Close()
	<-done
	pc.releaseAll()
	p.inFlight.Add(-pc.pending.Swap(0))

	p.mu.Lock()
	delete(p.conns, pc)
	p.mu.Unlock()
}

// acquire takes the locks for key and returns what frees them, or ctx's error
// when ctx ends first.
func (p *wireProxy) acquire(ctx context.Context, key string) (func(), error) {
	if key == exclusiveLock {
		if err := p.schema.Acquire(ctx, schemaUnits); err != nil {
			return nil, err
		}
		return func() { p.schema.Release(schemaUnits) }, nil
	}
	p.mu.Lock()
	l, ok := p.locks[key]
	if !ok {
		l = semaphore.NewWeighted(1)
		p.locks[key] = l
	}
	p.mu.Unlock()
	if err := p.schema.Acquire(ctx, 1); err != nil {
		return nil, err
	}
	if err := l.Acquire(ctx, 1); err != nil {
		p.schema.Release(1)
		return nil, err
	}
	return func() { l.Release(1); p.schema.Release(1) }, nil
}

func (p *wireProxy) clientToUpstream(pc *proxyConn) {
	r := bufio.NewReaderSize(pc.client, 64<<10)
	for {
		m, err := readWireMessage(r)
		if err != nil {
			if !errors.Is(err, io.EOF) && !errors.Is(err, net.ErrClosed) {
				p.logger.Debug("client read", slog.String("error", err.Error()))
			}
			return
		}
		expectsReply := m.msgFlags()&msgFlagMoreToCome == 0
		if key := m.lockKey(); key != "" && expectsReply {
			// A connection sends its next request only after the reply to this one
			// (or it is torn down, which releases the locks), so waiting here never
			// waits on ourselves.
			release, err := p.acquire(pc.ctx, key)
			if err != nil { // the pair was torn down while we waited
				return
			}
			pc.hold(m.requestID, release)
		}
		if expectsReply {
			pc.pending.Add(1)
			p.inFlight.Add(1)
		}
		if _, err := pc.upstream.Write(m.raw); err != nil {
			p.logger.Debug("upstream write", slog.String("error", err.Error()))
			return
		}
	}
}

func (p *wireProxy) upstreamToClient(pc *proxyConn) {
	r := bufio.NewReaderSize(pc.upstream, 64<<10)
	for {
		m, err := readWireMessage(r)
		if err != nil {
			if !errors.Is(err, io.EOF) && !errors.Is(err, net.ErrClosed) {
				p.logger.Debug("upstream read", slog.String("error", err.Error()))
			}
			return
		}
		final := m.msgFlags()&msgFlagMoreToCome == 0 // exhaust replies keep streaming
		if final && (m.opCode == opMsg || m.opCode == opReply || m.opCode == opCompressed) {
			// The write is done once FerretDB has answered: free its locks before the
			// client sees the reply, so the client's next request never finds them held.
			pc.releaseFor(m.responseTo)
			if pc.pending.Add(-1) >= 0 {
				p.inFlight.Add(-1)
			} else {
				pc.pending.Store(0)
			}
		}
		if _, err := pc.client.Write(m.raw); err != nil {
			p.logger.Debug("client write", slog.String("error", err.Error()))
			return
		}
	}
}

// shutdown waits up to drain for in-flight requests to be answered, then
// closes every connection, so the worker sees no clients when it stops.
func (p *wireProxy) shutdown(drain time.Duration) {
	deadline := time.Now().Add(drain)
	for p.inFlight.Load() > 0 && time.Now().Before(deadline) {
		time.Sleep(10 * time.Millisecond)
	}
	p.mu.Lock()
	for pc := range p.conns {
		pc.client.Close()
		pc.upstream.Close()
	}
	p.mu.Unlock()
	p.wg.Wait()
}
